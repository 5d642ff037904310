"""Drives on disk, clip datasets for training, importers (Udacity layout)."""
