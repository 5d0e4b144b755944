"""artemis.export."""
