"""artemis.core."""
