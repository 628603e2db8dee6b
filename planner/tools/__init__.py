"""The user-facing tools: command line, viewer, offscreen rendering."""
