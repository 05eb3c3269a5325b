"""Training: pairs of a split and the training loop (single process or DistributedDataParallel)."""
