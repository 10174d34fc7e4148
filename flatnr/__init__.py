"""flatnr: a workbench for Newton-Raphson tracking controllers."""
__version__ = "0.1.0"
