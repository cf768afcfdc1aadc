"""Data: the embedded synthetic benchmark, real-dataset loaders, preprocessing, batching."""
