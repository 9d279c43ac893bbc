"""Polynomial-chaos mathematics (no FMU knowledge): families, bases, designs, fit, statistics."""

from .basis import Basis
from .designs import (RULES, DesignError, check_design, condition_number, design_nodes, gauss_design,
                      hammersley, radical_inverse, unit_design)
from .families import Family, Hermite, Jacobi, Laguerre, Legendre, family_for_germ
from .fit import Fit, fit
from .indices import hyperbolic_indices, order_for_terms, tensor_indices, total_order_indices
from .statistics import (bandwidth, kde_pdf, mean, quantiles, sample_surrogate, sobol_indices, std, surrogate,
                         surrogate_nodes, variance)

__all__ = [
    "Basis", "DesignError", "Family", "Fit", "Hermite", "Jacobi", "Laguerre", "Legendre", "RULES",
    "bandwidth", "check_design", "condition_number", "design_nodes", "family_for_germ", "fit", "gauss_design",
    "hammersley", "hyperbolic_indices", "kde_pdf", "mean", "order_for_terms", "quantiles", "radical_inverse",
    "sample_surrogate", "sobol_indices", "std", "surrogate", "surrogate_nodes", "tensor_indices",
    "total_order_indices", "unit_design", "variance",
]
