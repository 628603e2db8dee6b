"""Learned per-body signed distance: data, stacked networks, training, evaluation, reconstruction."""
