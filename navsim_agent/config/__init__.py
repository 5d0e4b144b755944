"""Hydra configs for the NAVSIM devkit: ``agent/artemis_agent.yaml`` (``agent=artemis_agent``)."""
