"""flatnr.sim."""
