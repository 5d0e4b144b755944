"""artemis.model."""
