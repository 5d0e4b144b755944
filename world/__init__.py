"""artemis.world."""
