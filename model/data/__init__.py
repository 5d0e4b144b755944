"""Training data: the feature cache (built once per data, split and feature config) and the
torch Dataset, collate function and resumable DDP sampler over it."""
