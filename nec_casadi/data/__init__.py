"""Data and formats: tracks, motions, simulated scenes, dataset loaders."""
