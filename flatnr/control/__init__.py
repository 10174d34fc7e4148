"""flatnr.control."""
