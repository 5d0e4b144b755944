"""The hydra ``agent`` group: ``artemis_agent.yaml``."""
