"""flatnr.analysis."""
