"""Reports from the stored datasets alone: figures (matplotlib, Agg), tables, design loads, a Markdown
summary and a self-contained HTML report; several result folders compared side by side."""

from fmuq.report.figures import (distributions, evolution, histogram_pdf, loo_error, sobol, temporal,
                                 temporal_distribution)
from fmuq.report.summary import PendingReport, write_report
from fmuq.report.tables import Table, compare_methods, moments_table

__all__ = ["PendingReport", "Table", "compare_methods", "distributions", "evolution", "histogram_pdf", "loo_error", "moments_table",
           "sobol", "temporal", "temporal_distribution", "write_report"]
