"""Staged (perception, then end-to-end), resumable and distributed training of ARTEMIS."""
