"""ARTEMIS end-to-end driving planner: train (artemis.model), export (artemis.export), serve (artemis.service)."""

__version__ = "0.1.0"
