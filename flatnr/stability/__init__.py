"""flatnr.stability."""
