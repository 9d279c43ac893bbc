"""Reports from the stored datasets alone: figures (matplotlib, Agg), tables (Markdown, CSV), a summary."""

from fmuq.report.figures import evolution, histogram_pdf, loo_error, sobol, temporal_distribution
from fmuq.report.summary import write_report
from fmuq.report.tables import Table, compare_methods, moments_table

__all__ = ["Table", "compare_methods", "evolution", "histogram_pdf", "loo_error", "moments_table", "sobol",
           "temporal_distribution", "write_report"]
