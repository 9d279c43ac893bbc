"""fmuq: non-intrusive uncertainty quantification through FMI models (FMUs)."""

__version__ = "0.1.0"
