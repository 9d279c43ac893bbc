"""Marginal distributions of uncertain inputs and their standard "germ" variables.

Every physical marginal X is written as a function of one standard random variable xi (the germ) whose
measure carries an orthonormal polynomial family (Wiener-Askey scheme):

    uniform(lower, upper)              x = lower + (upper - lower) (xi + 1) / 2,  xi ~ U[-1, 1]   (Legendre)
    normal(mean, std)                  x = mean + std xi,                        xi ~ N(0, 1)     (Hermite)
    beta(alpha, beta, lower, upper)    x = lower + (upper - lower) (xi + 1) / 2,  xi ~ Beta on [-1, 1] (Jacobi)
    gamma(shape, scale, loc=0)         x = loc + scale xi,                       xi ~ Gamma(shape, 1) (Laguerre)
    lognormal(mu, sigma)               x = exp(mu + sigma xi),                   xi ~ N(0, 1)     (Hermite)
    scipy(dist=..., germ=uniform|normal, <shape/loc/scale>)
                                       x = F^-1(G(xi))  (iso-probabilistic transform, G the germ's CDF;
                                       default germ: uniform if the target is bounded on both sides, else normal)

Jacobi convention: the germ of Beta(alpha, beta) lives on [-1, 1] with density proportional to
(1 - x)^(beta - 1) (1 + x)^(alpha - 1), i.e. (xi + 1) / 2 ~ Beta(alpha, beta) as in scipy.stats.beta. Its
polynomials are the Jacobi polynomials P^(a, b) with a = beta - 1, b = alpha - 1 (weight (1-x)^a (1+x)^b).
Germ parameters are always the Beta shape parameters, never the Jacobi exponents.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats


class DistributionError(ValueError):
    """Invalid distribution name or parameters (the message is one line)."""


GERM_FAMILIES: tuple[str, ...] = ("legendre", "hermite", "jacobi", "laguerre")

DISTRIBUTION_PARAMETERS: dict[str, tuple[str, ...]] = {
    "uniform": ("lower", "upper"),
    "normal": ("mean", "std"),
    "beta": ("alpha", "beta", "lower", "upper"),
    "gamma": ("shape", "scale"),
    "lognormal": ("mu", "sigma"),
    "scipy": ("dist",),
}
"""Required keys per distribution name (used for study-file messages)."""

OPTIONAL_PARAMETERS: dict[str, tuple[str, ...]] = {
    "uniform": (),
    "normal": (),
    "beta": (),
    "gamma": ("loc",),
    "lognormal": (),
    "scipy": ("germ",),  # plus the scipy distribution's own shape/loc/scale keys
}


def _positive(name: str, key: str, value: float) -> float:
    value = _number(name, key, value)
    if not value > 0:
        raise DistributionError(f"{name}: {key} must be > 0, got {value:g}")
    return value


def _number(name: str, key: str, value: Any) -> float:
    if isinstance(value, bool):
        raise DistributionError(f"{name}: {key} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise DistributionError(f"{name}: {key} must be a number, got {value!r}") from None
    if not np.isfinite(out):
        raise DistributionError(f"{name}: {key} must be finite, got {value!r}")
    return out


def _interval(name: str, lower: Any, upper: Any) -> tuple[float, float]:
    lo, hi = _number(name, "lower", lower), _number(name, "upper", upper)
    if not lo < hi:
        raise DistributionError(f"{name}: lower must be < upper, got lower={lo:g}, upper={hi:g}")
    return lo, hi


class _FrozenMoments:
    """Mean, std and support of the frozen scipy distribution `_dist` that a subclass holds."""

    @property
    def mean(self) -> float:
        return float(self._dist.mean())

    @property
    def std(self) -> float:
        return float(self._dist.std())

    @property
    def support(self) -> tuple[float, float]:
        lo, hi = self._dist.support()
        return float(lo), float(hi)


@dataclass
class Germ(_FrozenMoments):
    """The standard random variable xi of one germ dimension, with its polynomial family."""

    family: str
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.family not in GERM_FAMILIES:
            raise DistributionError(
                f"unknown germ family {self.family!r}; valid: {', '.join(GERM_FAMILIES)}")
        p = dict(self.params)
        if self.family == "jacobi":
            p = {"alpha": _positive("jacobi germ", "alpha", p.get("alpha", 1.0)),
                 "beta": _positive("jacobi germ", "beta", p.get("beta", 1.0))}
        elif self.family == "laguerre":
            p = {"shape": _positive("laguerre germ", "shape", p.get("shape", 1.0))}
        elif p:
            raise DistributionError(f"{self.family} germ takes no parameters, got {sorted(p)}")
        self.params = p
        self._dist = self._scipy()

    def _scipy(self):
        if self.family == "legendre":
            return stats.uniform(loc=-1.0, scale=2.0)
        if self.family == "hermite":
            return stats.norm()
        if self.family == "jacobi":
            return stats.beta(self.params["alpha"], self.params["beta"], loc=-1.0, scale=2.0)
        return stats.gamma(self.params["shape"])

    def pdf(self, xi):
        return self._dist.pdf(xi)

    def cdf(self, xi):
        return self._dist.cdf(xi)

    def ppf(self, q):
        return self._dist.ppf(q)

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        return self.ppf(np.random.default_rng(rng).random(n))


    def polynomials(self):
        """The orthonormal polynomial family of this germ's probability measure."""
        from fmuq.chaos.families import family_for_germ

        return family_for_germ(self)


@dataclass
class Distribution(_FrozenMoments):
    """A physical marginal, expressed through its germ: x = to_physical(xi).

    The map is one of three kinds (kept as data, not closures, so a Distribution pickles to worker processes):
    "affine" x = shift + scale xi, "log" x = exp(shift + scale xi), "iso" x = F^-1(G(xi)).
    """

    name: str
    params: dict
    germ: Germ
    _dist: Any = field(repr=False)
    _kind: str = field(default="affine", repr=False)
    _shift: float = field(default=0.0, repr=False)
    _scale: float = field(default=1.0, repr=False)

    def to_physical(self, xi):
        xi = np.asarray(xi, dtype=float)
        if self._kind == "affine":
            return self._shift + self._scale * xi
        if self._kind == "log":
            return np.exp(self._shift + self._scale * xi)
        return self._dist.ppf(self.germ.cdf(xi))

    def to_germ(self, x):
        x = np.asarray(x, dtype=float)
        if self._kind == "affine":
            return (x - self._shift) / self._scale
        if self._kind == "log":
            with np.errstate(divide="ignore", invalid="ignore"):
                return (np.log(x) - self._shift) / self._scale
        return self.germ.ppf(self._dist.cdf(x))

    def pdf(self, x):
        return self._dist.pdf(x)

    def cdf(self, x):
        return self._dist.cdf(x)

    def ppf(self, q):
        return self._dist.ppf(q)

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Draw n values by sampling the germ and mapping it (so the germ draw is reproducible)."""
        return self.to_physical(self.germ.sample(n, rng))



def _check_keys(name: str, params: dict, extra_ok: bool = False) -> None:
    required = DISTRIBUTION_PARAMETERS[name]
    missing = [k for k in required if k not in params]
    if missing:
        raise DistributionError(
            f"{name}: missing parameter(s) {', '.join(missing)}; expected {', '.join(required)}")
    allowed = set(required) | set(OPTIONAL_PARAMETERS[name])
    unknown = sorted(k for k in params if k not in allowed)
    if unknown and not extra_ok:
        expected = ", ".join(required + OPTIONAL_PARAMETERS[name])
        raise DistributionError(f"{name}: unknown parameter(s) {', '.join(unknown)}; expected {expected}")


def _affine(name, params, germ, dist, shift, scale) -> Distribution:
    return Distribution(name, params, germ, dist, "affine", float(shift), float(scale))


def make_distribution(name: str, **params: Any) -> Distribution:
    """Build a marginal by name; raises DistributionError (one line) for bad names or parameters."""
    if name not in DISTRIBUTION_PARAMETERS:
        raise DistributionError(
            f"unknown distribution {name!r}; valid: {', '.join(DISTRIBUTION_PARAMETERS)}")
    _check_keys(name, params, extra_ok=(name == "scipy"))
    if name == "uniform":
        lo, hi = _interval(name, params["lower"], params["upper"])
        half = (hi - lo) / 2
        return _affine(name, {"lower": lo, "upper": hi}, Germ("legendre"),
                       stats.uniform(loc=lo, scale=hi - lo), lo + half, half)
    if name == "normal":
        mean = _number(name, "mean", params["mean"])
        std = _positive(name, "std", params["std"])
        return _affine(name, {"mean": mean, "std": std}, Germ("hermite"),
                       stats.norm(loc=mean, scale=std), mean, std)
    if name == "beta":
        a = _positive(name, "alpha", params["alpha"])
        b = _positive(name, "beta", params["beta"])
        lo, hi = _interval(name, params["lower"], params["upper"])
        half = (hi - lo) / 2
        return _affine(name, {"alpha": a, "beta": b, "lower": lo, "upper": hi},
                       Germ("jacobi", {"alpha": a, "beta": b}),
                       stats.beta(a, b, loc=lo, scale=hi - lo), lo + half, half)
    if name == "gamma":
        k = _positive(name, "shape", params["shape"])
        scale = _positive(name, "scale", params["scale"])
        loc = _number(name, "loc", params.get("loc", 0.0))
        return _affine(name, {"shape": k, "scale": scale, "loc": loc}, Germ("laguerre", {"shape": k}),
                       stats.gamma(k, loc=loc, scale=scale), loc, scale)
    if name == "lognormal":
        mu = _number(name, "mu", params["mu"])
        sigma = _positive(name, "sigma", params["sigma"])
        return Distribution(name, {"mu": mu, "sigma": sigma}, Germ("hermite"),
                            stats.lognorm(sigma, scale=np.exp(mu)), "log", mu, sigma)
    return _scipy_distribution(params)


def _scipy_distribution(params: dict) -> Distribution:
    params = dict(params)
    dist_name = params.pop("dist")
    germ_name = params.pop("germ", None)
    if germ_name is not None and germ_name not in SCIPY_GERMS:
        raise DistributionError(f"scipy: germ must be 'uniform' or 'normal', got {germ_name!r}")
    rv = getattr(stats, str(dist_name), None)
    if not isinstance(rv, stats.rv_continuous):
        raise DistributionError(f"scipy: {dist_name!r} is not a continuous distribution in scipy.stats")
    values = {k: _number(f"scipy {dist_name}", k, v) for k, v in params.items()}
    try:
        frozen = rv(**values)
        median = float(frozen.ppf(0.5))
    except TypeError as exc:
        shapes = rv.shapes or ""
        raise DistributionError(
            f"scipy {dist_name}: bad parameters {sorted(values)} (shapes: {shapes or 'none'}; "
            f"plus loc, scale): {exc}") from None
    if not np.isfinite(median):
        raise DistributionError(f"scipy {dist_name}: invalid parameter values {values}")
    if germ_name is None:
        germ_name = default_scipy_germ(frozen)
    germ = Germ(SCIPY_GERMS[germ_name])
    return Distribution("scipy", {"dist": dist_name, "germ": germ_name, **values}, germ, frozen, "iso")


SCIPY_GERMS = {"uniform": "legendre", "normal": "hermite"}


def default_scipy_germ(frozen) -> str:
    """'uniform' for a target bounded on both sides, else 'normal'.

    x = F^-1(G(xi)) is smooth in xi only where the tails match: a uniform germ maps its bounded ends onto an
    unbounded tail (x -> inf as xi -> 1, a singularity the polynomials cannot follow: a Weibull std 2.4 % off
    at order 12), while the normal germ's own tails carry the target's (0.02 %).
    """
    lo, hi = frozen.support()
    return "uniform" if np.isfinite(lo) and np.isfinite(hi) else "normal"


def make_germ(family: str, **params: Any) -> Germ:
    """A germ by family name ("legendre", "hermite", "jacobi"(alpha, beta), "laguerre"(shape))."""
    return Germ(family, params)
