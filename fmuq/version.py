"""The fmuq version string (no fmuq imports: the store writes it into every results file)."""

__version__ = "0.1.0"
