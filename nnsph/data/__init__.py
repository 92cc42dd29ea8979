"""Training-data files: the dataset folder layout (metadata.json + HDF5 shards)."""
