"""flatnr.reference."""
