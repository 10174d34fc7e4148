"""flatnr.artifacts."""
