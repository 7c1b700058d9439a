"""Resampling schemes: pure functions ``(weights (N,), rng) -> indices (N,)``, in a registry.

weights must be normalized (sum 1).  Each scheme keeps particle i about
N * w_i times in expectation; they differ in variance (multinomial the most,
systematic and residual the least).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Resampler = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def _select(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Index j with C_{j-1} < u <= C_j for each sorted u (paper eq 25)."""
    c = np.cumsum(weights)
    c[-1] = 1.0  # guard against round-off leaving the last u above C_N
    return np.minimum(np.searchsorted(c, u, side="left"), len(weights) - 1)


def systematic(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Paper eqs 23-25: one uniform u_1 in [0, 1/N), then u_i = u_1 + (i - 1)/N."""
    n = len(weights)
    return _select(weights, (rng.random() + np.arange(n)) / n)


def stratified(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform draw in each stratum [(i - 1)/N, i/N)."""
    n = len(weights)
    return _select(weights, (rng.random(n) + np.arange(n)) / n)


def multinomial(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """N independent draws from the weights."""
    n = len(weights)
    return _select(weights, np.sort(rng.random(n)))


def residual(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """floor(N w_i) copies of each particle, the rest drawn multinomially from the remainders."""
    n = len(weights)
    counts = np.floor(n * weights).astype(np.int64)
    rest = n - counts.sum()
    idx = np.repeat(np.arange(n), counts)
    if rest > 0:
        remainder = n * weights - counts
        remainder /= remainder.sum()
        idx = np.concatenate([idx, _select(remainder, np.sort(rng.random(rest)))])
    return idx


SCHEMES: dict[str, Resampler] = {
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
    "multinomial": multinomial,
}


def resampler(name: str) -> Resampler:
    """The scheme called ``name``; ValueError naming the known ones otherwise."""
    try:
        return SCHEMES[name]
    except KeyError:
        raise ValueError(f"unknown resampling scheme {name!r}, expected one of {', '.join(SCHEMES)}") from None


def effective_sample_size(weights: np.ndarray) -> float:
    """1 / sum w^2 for normalized weights."""
    return float(1.0 / np.sum(np.square(weights)))
