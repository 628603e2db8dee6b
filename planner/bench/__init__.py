"""Benchmarks: each writes JSON; figures are medians after warm-up, measured side by side in one run."""
