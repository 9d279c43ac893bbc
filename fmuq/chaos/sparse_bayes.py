"""Sparse Bayesian learning (automatic relevance determination) of a chaos support: the "sbl" path.

Each candidate term m gets a zero-mean Gaussian prior of its own precision alpha_m; the precisions and the noise
precision beta are chosen by maximising the marginal likelihood (evidence) of the runs,

    L = -1/2 (N log 2 pi + log|C| + t^T C^-1 t),   C = I / beta + Phi_a diag(1 / alpha_a) Phi_a^T,

where only the active terms (finite alpha) enter (Tipping, J. Mach. Learn. Res. 1, 2001). A term whose evidence
is best served by alpha = infinity is pruned. The fast sequential algorithm (Tipping & Faul, AISTATS 2003) adds,
re-estimates or deletes one term per step, whichever raises L most, from the sparsity and quality factors s_m,
q_m in closed form; it is the solver of Bayesian compressive sensing for chaos (Sargsyan, Safta, Najm et al.,
Int. J. Uncertain. Quantif. 4, 2014; UQLab's BCS). Why here: the evidence penalises a term by how little of the
runs it explains beyond what is already in, not by a leave-one-out estimate that the path itself has
optimised, so it may prune the terms that are exactly zero where a LOO-steered path keeps them.

The Gram matrix Phi^T Phi of the candidates is formed once; a step costs O(M k) for M candidates and k active
terms (k < N), so a few hundred candidates and 50 runs take milliseconds per step. The constant is not a
candidate: the runs and the columns are centred (as the LARS path works).

Measured on the 8-D borehole (50 runs): over the whole hyperbolic degree-6 basis (497 terms) the evidence
keeps junk and lets the noise estimate collapse (14 of 60 plain designs within 1 %; degree 3: 24), so
sparse_fit uses it only to prune and extend the admissible path's support (bayes_support): 176 of 180
sequential designs within 1 % instead of 172.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .basis import Basis


@dataclass
class BayesFit:
    """Result of sbl(): the active terms (columns of Phi), their posterior and the hyperparameters."""

    active: np.ndarray        # (k,) columns of Phi with finite alpha, in the order they entered
    alpha: np.ndarray         # (k,) their prior precisions
    mean: np.ndarray          # (k,) posterior mean of their coefficients
    covariance: np.ndarray    # (k, k) posterior covariance
    beta: float               # noise precision (1 / sigma^2)
    evidence: float           # log marginal likelihood at the optimum
    steps: int

    def ranked(self, Phi: np.ndarray) -> np.ndarray:
        """The active columns by decreasing share of the variance, mean_j^2 |phi_j|^2 (phi_j centred)."""
        Pc = Phi[:, self.active] - Phi[:, self.active].mean(axis=0)
        share = self.mean**2 * np.sum(Pc**2, axis=0)
        return self.active[np.argsort(-share, kind="stable")]


def log_evidence(Phi: np.ndarray, t: np.ndarray, active: np.ndarray, alpha: np.ndarray, beta: float) -> float:
    """L of the centred runs t under the prior (active, alpha) and noise precision beta, from the N x N C
    (a brute-force formula: the independent check of the fast updates)."""
    n = len(t)
    P = Phi[:, active] - Phi[:, active].mean(axis=0) if len(active) else np.zeros((n, 0))
    C = np.eye(n) / beta + (P / alpha) @ P.T
    _, logdet = np.linalg.slogdet(C)
    return float(-0.5 * (n * np.log(2 * np.pi) + logdet + t @ np.linalg.solve(C, t)))


def _posterior(G_aa, b_a, alpha, beta):
    """Posterior covariance and mean of the active coefficients: Sigma = (A + beta Phi^T Phi)^-1."""
    H = np.diag(alpha) + beta * G_aa
    Linv = np.linalg.inv(np.linalg.cholesky(H))
    Sigma = Linv.T @ Linv
    return Sigma, beta * Sigma @ b_a


def sbl(Phi: np.ndarray, y: np.ndarray, max_steps: int | None = None, max_terms: int | None = None,
        tol: float = 1e-6, noise_every: int = 1, noise_floor: float = 1e-10,
        noise_fixed: float | None = None) -> BayesFit:
    """Tipping & Faul's fast marginal-likelihood maximisation of y (n,) on the candidate columns Phi (n, M).

    Each step takes the action (add a term, re-estimate its alpha, delete it) with the largest gain in L; the
    noise precision is re-estimated every `noise_every` steps by beta = (N - gamma) / |y - Phi mu|^2, gamma =
    sum(1 - alpha_j Sigma_jj) (Tipping 2001, eq. 46), its variance kept above noise_floor x var(y). Stops when
    no action gains more than tol (in units of L) or at max_steps. max_terms caps the active set (< n).
    noise_fixed holds the noise variance instead (on the borehole's admissible supports 1e-5 .. 1e-6 of the
    variance did as well as the evidence's own estimate, 1e-3 .. 1e-4 worse).
    """
    Phi = np.asarray(Phi, float)
    n, M = Phi.shape
    t = np.asarray(y, float).reshape(-1)
    t = t - t.mean()
    P = Phi - Phi.mean(axis=0)
    G = P.T @ P
    g = np.diag(G).copy()
    b = P.T @ t
    tt = float(t @ t)
    limit = min(n - 2, M if max_terms is None else max_terms)
    steps_cap = 20 * M + 100 if max_steps is None else max_steps
    usable = g > 1e-12 * max(1.0, float(g.max(initial=0.0)))
    if tt <= 0 or not usable.any() or limit < 1:
        return BayesFit(np.zeros(0, int), np.zeros(0), np.zeros(0), np.zeros((0, 0)), np.inf, np.inf, 0)
    var_floor = noise_floor * tt / n
    beta = 1.0 / max(0.1 * tt / n, var_floor) if noise_fixed is None else 1.0 / noise_fixed
    quality = np.where(usable, b**2 / np.where(usable, g, 1.0), -np.inf)
    first = int(np.argmax(quality))
    active = [first]
    alpha = np.array([g[first] / max(quality[first] - 1.0 / beta, 1e-12 * g[first])])
    steps = 0
    while True:
        a = np.array(active)
        Sigma, mu = _posterior(G[np.ix_(a, a)], b[a], alpha, beta)
        if noise_fixed is None and steps % noise_every == 0 and steps:
            resid = tt - 2 * mu @ b[a] + mu @ G[np.ix_(a, a)] @ mu
            gamma = float(np.sum(1.0 - alpha * np.diag(Sigma)))
            new_beta = max(n - gamma, 1e-3) / max(resid, var_floor * n)
            if abs(np.log(new_beta / beta)) > 1e-9:
                beta = min(new_beta, 1.0 / var_floor)
                Sigma, mu = _posterior(G[np.ix_(a, a)], b[a], alpha, beta)
        GS = G[:, a] @ Sigma
        S = beta * g - beta**2 * np.einsum("ij,ij->i", GS, G[:, a])
        Q = beta * b - beta**2 * GS @ b[a]
        s, q = S.copy(), Q.copy()
        denom = alpha - S[a]
        s[a] = alpha * S[a] / denom
        q[a] = alpha * Q[a] / denom
        theta = q**2 - s
        gain = np.full(M, -np.inf)
        out = usable.copy()
        out[a] = False
        grow = out & (theta > 0) & (len(active) < limit)
        gain[grow] = (Q[grow]**2 - S[grow]) / S[grow] + np.log(S[grow] / Q[grow]**2)
        keep = theta[a] > 0
        new_alpha = np.where(keep, s[a]**2 / np.where(keep, theta[a], 1.0), np.inf)
        delta = 1.0 / new_alpha - 1.0 / alpha
        with np.errstate(divide="ignore", invalid="ignore"):
            re = Q[a]**2 / (S[a] + 1.0 / delta) - np.log1p(S[a] * delta)
        re = np.where(keep & (delta != 0), re, 0.0)
        if len(active) > 1:
            with np.errstate(divide="ignore", invalid="ignore"):
                drop = Q[a]**2 / (S[a] - alpha) - np.log1p(-S[a] / alpha)
            re = np.where(keep, re, drop)
        gain[a] = np.where(keep | (len(active) > 1), re, -np.inf)
        j = int(np.argmax(gain))
        if not np.isfinite(gain[j]) or gain[j] <= 2 * tol or steps >= steps_cap:
            break
        steps += 1
        if j in active:
            k = active.index(j)
            if keep[k]:
                alpha[k] = new_alpha[k]
            else:
                del active[k]
                alpha = np.delete(alpha, k)
        else:
            active.append(j)
            alpha = np.append(alpha, s[j]**2 / theta[j])
    a = np.array(active)
    Sigma, mu = _posterior(G[np.ix_(a, a)], b[a], alpha, beta)
    return BayesFit(a, alpha, mu, Sigma, float(beta), log_evidence(Phi, t, a, alpha, beta), steps)


SHARE = 0.7
"""Most terms bayes_support keeps, as a share of the runs. Uncapped, the evidence kept up to n - 1 terms on the
borehole (40 runs: median 36), whose least-squares refit nearly interpolates: corrected LOO 4e-8 on a design
1.3 % off. Measured on the admissible loop's borehole designs (within 1 % at 40 / 50 / 60 runs; designs with a
LOO < 1e-5): uncapped 68/90, 179/180, 90/90 (3, 2, 3); 0.8 71, 175, 90 (0, 0, 1); 0.7 70, 176, 90 (none);
0.6 65, 174 (none); the admissible support alone 62, 172, 90."""


def bayes_support(families: Sequence, X: np.ndarray, Y: np.ndarray, rows: np.ndarray, order: int, q: float,
                  energy: float = 0.9999, max_components: int = 10) -> np.ndarray:
    """The support sbl() keeps (multi-indices, the constant first) among rows and their admissible forward
    neighbours (fmuq.chaos.sequential.forward_neighbours: one degree higher in one input, within the degree /
    q-norm limit), one sbl per principal component of the runs Y (N, T), the noise estimated by the evidence.

    Why: a path steered by the corrected LOO keeps terms that are exactly zero for the model and stops before
    the small interactions whose parents it holds; the evidence prices each term against the others at once.
    Measured on the 8-D borehole (the 180 final sequential 50-run designs of the admissible solver): the
    admissible support within 1 % on 172, this one on 176, first order within 0.01 on 179 and 180 (SHARE).
    """
    from .sequential import forward_neighbours
    from .sparse_fit import principal_scores
    rows = np.asarray(rows, int)
    cand = np.vstack([rows, forward_neighbours(rows, order, q)])
    if np.any(cand[0]):
        raise ValueError("bayes_support: rows[0] must be the constant")
    A = Basis(tuple(families), cand).evaluate(np.asarray(X, float))
    kept: list[int] = []
    for z in principal_scores(np.asarray(Y, float).reshape(len(X), -1), energy, max_components).T:
        for j in sbl(A[:, 1:], z, max_terms=max(1, int(SHARE * len(X)) - 1)).ranked(A[:, 1:]) + 1:
            if int(j) not in kept:
                kept.append(int(j))
    return cand[np.r_[0, kept].astype(int)]
