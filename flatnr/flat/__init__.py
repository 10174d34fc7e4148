"""flatnr.flat."""
