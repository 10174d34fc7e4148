"""flatnr.interop."""
