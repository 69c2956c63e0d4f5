"""Data for the experiments: loaders and the committed summaries (package data)."""
