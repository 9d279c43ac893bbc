"""Morris elementary effects: which of tens of inputs matter at all, from r (d + 1) runs.

A trajectory starts at a random point of a p-level grid in the unit cube and moves one input at a time by
Delta; each move gives one elementary effect EE_i = (f(x + Delta e_i) - f(x)) / Delta of that input.
Over r trajectories (Morris 1991; Campolongo, Cariboni & Saltelli 2007):

    mu_i = mean EE_i,   mu*_i = mean |EE_i|  (the importance measure),   sigma_i = std EE_i (nonlinearity / interactions)

The grid lives in probability space: level j of p is the quantile u = (j + 1/2) / p of each germ (so
unbounded germs get finite nodes), Delta = 1/2 (a jump of p/2 levels, Morris' recommended choice), and an
effect is measured per unit of probability: a uniform input on [a, b] with slope c has EE = c (b - a).
An input is called inert when its mu* stays below `threshold` times the largest mu* at every output and
time where anything scatters: it can be fixed at its nominal value before a chaos study.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass
class MorrisDesign:
    """r trajectories of d + 1 runs each: unit (runs, d) in (0, 1), germ values xi (runs, d)."""

    unit: np.ndarray
    xi: np.ndarray
    moved: np.ndarray        # (r, d): which input trajectory t moves at step k (run t(d+1)+k -> +k+1)
    delta: np.ndarray        # (r, d): the signed step of that move in probability units (+-1/2)
    levels: int

    @property
    def trajectories(self) -> int:
        return self.moved.shape[0]


def morris_design(germs: Sequence, trajectories: int = 10, levels: int = 4, seed: int | None = 0) -> MorrisDesign:
    """Random Morris trajectories on the quantile grid (j + 1/2)/p of each germ; levels p must be even."""
    d = len(germs)
    if d < 1:
        raise ValueError("Morris screening needs at least one uncertain quantity")
    if levels < 2 or levels % 2:
        raise ValueError(f"Morris levels must be an even number >= 2, got {levels}")
    if trajectories < 2:
        raise ValueError(f"Morris screening needs >= 2 trajectories (for sigma), got {trajectories}")
    rng = np.random.default_rng(0 if seed is None else seed)
    jump = levels // 2
    grid = (np.arange(levels) + 0.5) / levels
    unit = np.empty((trajectories * (d + 1), d))
    moved = np.empty((trajectories, d), int)
    delta = np.empty((trajectories, d))
    for t in range(trajectories):
        level = rng.integers(0, levels, d)
        up = level + jump < levels                         # the move that stays on the grid
        order = rng.permutation(d)
        rows = [grid[level].copy()]
        for k, i in enumerate(order):
            step = jump if up[i] else -jump
            level[i] += step
            rows.append(grid[level].copy())
            moved[t, k] = i
            delta[t, k] = step / levels
        unit[t * (d + 1):(t + 1) * (d + 1)] = rows
    xi = np.column_stack([g.ppf(unit[:, k]) for k, g in enumerate(germs)])
    return MorrisDesign(unit, xi, moved, delta, levels)


def elementary_effects(design: MorrisDesign, values: np.ndarray) -> np.ndarray:
    """EE (r, d, ...) for values (runs, ...) at the design's runs (in its order)."""
    values = np.asarray(values, float)
    r, d = design.moved.shape
    if values.shape[0] != r * (d + 1):
        raise ValueError(f"values must have {r * (d + 1)} runs for {r} trajectories in {d} dimensions, "
                         f"got {values.shape[0]}")
    v = values.reshape((r, d + 1) + values.shape[1:])
    diff = v[:, 1:] - v[:, :-1]                              # (r, d, ...) in move order
    ee = np.empty_like(diff)
    shape = (1,) * (values.ndim - 1)
    for t in range(r):
        ee[t, design.moved[t]] = diff[t] / design.delta[t].reshape((d,) + shape)
    return ee


@dataclass
class MorrisIndices:
    mu: np.ndarray           # (d, ...)
    mu_star: np.ndarray
    sigma: np.ndarray


def morris_indices(design: MorrisDesign, values: np.ndarray) -> MorrisIndices:
    """mu, mu* and sigma (ddof 1) of the elementary effects per input and output column."""
    ee = elementary_effects(design, values)
    return MorrisIndices(ee.mean(axis=0), np.abs(ee).mean(axis=0), ee.std(axis=0, ddof=1))


@dataclass
class Verdict:
    """The screening's answer per named quantity: its relative importance and inert or not."""

    names: list[str]
    score: np.ndarray        # max over columns of mu*_group / max_groups mu* (0..1)
    threshold: float

    @property
    def inert(self) -> list[str]:
        return [n for n, s in zip(self.names, self.score) if s < self.threshold]

    @property
    def influential(self) -> list[str]:
        return [n for n, s in zip(self.names, self.score) if s >= self.threshold]

    def line(self) -> str:
        ranked = sorted(zip(self.names, self.score), key=lambda p: -p[1])
        shown = ", ".join(f"{n} {s:.2g}" for n, s in ranked)
        return (f"Morris screening (mu* relative to the largest, threshold {self.threshold:g}): inert "
                f"{', '.join(self.inert) or 'none'}; influential {', '.join(self.influential) or 'none'} "
                f"[{shown}]")


def screening_verdict(mu_star: np.ndarray, names: Sequence[str], groups: Sequence[Sequence[int]] | None = None,
                      threshold: float = 0.05) -> Verdict:
    """Group mu* (d, ...) by quantity (a KL input's modes: the largest of them) and judge each group."""
    mu_star = np.asarray(mu_star, float).reshape(mu_star.shape[0], -1)
    groups = [[k] for k in range(mu_star.shape[0])] if groups is None else [list(g) for g in groups]
    per_group = np.array([mu_star[g].max(axis=0) for g in groups])          # (groups, columns)
    top = per_group.max(axis=0)
    live = top > 0
    if not live.any():
        return Verdict(list(names), np.zeros(len(groups)), threshold)
    score = (per_group[:, live] / top[live]).max(axis=1)
    return Verdict(list(names), score, threshold)
