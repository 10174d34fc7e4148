"""flatnr.core."""
