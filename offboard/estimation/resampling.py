"""Resampling schemes returning ancestor indices, and the effective sample size (eq. 20).

Each scheme takes normalized weights (M,) and a numpy Generator and returns ancestor indices (M,)
int: particle i of the new population is copy of particle ``ancestors[i]``. All three are
unbiased: the expected number of copies of particle m is M * w[m].
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Resampler = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def normalized_weights(logw: np.ndarray) -> np.ndarray:
    """Log-weights (M,) -> normalized weights (M,) summing to 1 (eq. 19, computed stably)."""
    w = np.exp(logw - np.max(logw))
    w /= w.sum()
    return w


def ess(w: np.ndarray) -> float:
    """Effective sample size 1 / sum(w^2) of normalized weights (M,) (eq. 20): M down to 1."""
    return float(1.0 / np.dot(w, w))


def _inverse_cdf(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices i with cdf[i-1] <= u < cdf[i] for sorted uniforms u (M,) in [0, 1)."""
    cdf = np.cumsum(w)
    cdf[-1] = 1.0  # rounding must not leave a uniform beyond the last particle
    return np.searchsorted(cdf, u, side="right")


def systematic(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform shifted over M equal strata: the lowest-variance of the three."""
    m = w.shape[0]
    return _inverse_cdf(w, (rng.random() + np.arange(m)) / m)


def stratified(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One independent uniform in each of M equal strata."""
    m = w.shape[0]
    return _inverse_cdf(w, (rng.random(m) + np.arange(m)) / m)


def multinomial(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """M independent draws from the weights (sorted uniforms via exponential spacings, each
    -log(1 - u) of a uniform u: the compiled scheme's draws, ``update_kernel``)."""
    m = w.shape[0]
    e = -np.log1p(-rng.random(m + 1))
    u = np.cumsum(e[:-1]) / e.sum()
    return _inverse_cdf(w, u)


def scheme_draws(name: str, rng: np.random.Generator, m: int) -> np.ndarray:
    """The uniforms the compiled scheme called ``name`` takes from rng for M particles
    (``update_kernel.resample_shrink_drawn_into``): one (systematic), M (stratified) or M + 1
    (multinomial, which the kernel turns into exponentials by inversion)."""
    if name == "systematic":
        return np.array([rng.random()])
    return rng.random(m if name == "stratified" else m + 1)


SCHEMES: dict[str, Resampler] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
}


def resampler(name: str) -> Resampler:
    """The scheme called ``name``; KeyError names the known ones."""
    try:
        return SCHEMES[name]
    except KeyError:
        raise KeyError(f"unknown resampling scheme {name!r}; known: {', '.join(SCHEMES)}") from None
