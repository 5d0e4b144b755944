"""artemis.service."""
