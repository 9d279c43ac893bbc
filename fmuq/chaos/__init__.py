"""Polynomial-chaos mathematics (no FMU knowledge): families, bases, designs, fit, statistics."""

from .basis import Basis
from .bootstrap import BootstrapIntervals, bootstrap_intervals
from .designs import (RULES, DesignError, check_design, condition_number, design_nodes, gauss_design,
                      hammersley, radical_inverse, unit_design)
from .families import Family, Hermite, Jacobi, Laguerre, Legendre, family_for_germ
from .fit import Fit, fit, node_groups
from .indices import hyperbolic_indices, order_for_terms, tensor_indices, total_order_indices
from .statistics import (ROUNDOFF, bandwidth, kde_pdf, mean, quantiles, roundoff_variance, sample_surrogate,
                         sobol_indices, std, surrogate, surrogate_nodes, variance)

__all__ = [
    "Basis", "BootstrapIntervals", "DesignError", "ROUNDOFF", "bootstrap_intervals", "node_groups",
    "roundoff_variance", "Family", "Fit", "Hermite", "Jacobi", "Laguerre", "Legendre", "RULES",
    "bandwidth", "check_design", "condition_number", "design_nodes", "family_for_germ", "fit", "gauss_design",
    "hammersley", "hyperbolic_indices", "kde_pdf", "mean", "order_for_terms", "quantiles", "radical_inverse",
    "sample_surrogate", "sobol_indices", "std", "surrogate", "surrogate_nodes", "tensor_indices",
    "total_order_indices", "unit_design", "variance",
]
