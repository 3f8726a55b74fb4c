"""Normalized scores and their aggregates: rliable's estimators inside a stratified bootstrap.

A return is normalized per task by its reference returns, (return - random) / (optimal - random),
from the paper's appendix F (`rcrl_backend/data/reference_scores.json`): every dm_control task is
0..1000; a gymnasium env has the paper's figures for its own reward (the v4 figures, used for v5),
so they apply where a run's evaluated return is the env's own return on the same episodes.
A run's `final` score is its last evaluation; its `auc` is the mean normalized return over all its
evaluation points (the area under the normalized learning curve per evaluation interval, the
curve's first point included).

Aggregates over a (runs, tasks) score matrix are rliable's four estimators, written out here with
numpy and scipy as rliable defines them (`iqm`, `mean`, `median`, `optimality_gap`: rliable itself
weighs 157 MB with pandas, statsmodels, arch and seaborn for these one-liners, and its `library`
module does not import with pandas 3; `tests/test_report.py` holds them to its definitions), each
with a 95% percentile interval from a stratified bootstrap: `scipy.stats.bootstrap` with every
task's column as its own sample, so runs are resampled within each task (what rliable's
`get_interval_estimates` does). Performance profiles are rliable's run-score distribution, the
fraction of (run, task) scores above tau, with the same bootstrap's bands.
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
from scipy import stats


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of every (run, task) score: the 25%-trimmed mean of all of them."""
    return stats.trim_mean(scores, proportiontocut=0.25, axis=None)


def mean(scores: np.ndarray) -> float:
    """The mean over tasks of each task's mean score."""
    return np.mean(np.mean(scores, axis=0))


def median(scores: np.ndarray) -> float:
    """The median over tasks of each task's mean score."""
    return np.median(np.mean(scores, axis=0))


def optimality_gap(scores: np.ndarray, gamma: float = 1.0) -> float:
    """How far the scores fall short of `gamma` on average, scores above it counted as `gamma`."""
    return gamma - np.mean(np.minimum(scores, gamma))


AGGREGATES = {"IQM": iqm, "mean": mean, "median": median, "optimality gap": optimality_gap}


def references() -> dict:
    return json.loads(resources.files("rcrl_backend").joinpath("data/reference_scores.json").read_text())


def reference(env: tuple[str, ...], own_reward: bool, table: dict | None = None) -> tuple[float, float] | None:
    """(random, optimal) return of a task on `env` (("dmc", domain, task) or ("gym", id)), or None
    when the paper gives none: a gymnasium env scored by a reward other than its own, or not listed."""
    table = table or references()
    if env[:1] == ("dmc",):
        ref = table["dm_control"]
    elif env[:1] == ("gym",) and own_reward:
        ref = table["gym"].get(env[1].rsplit("-v", 1)[0])
    else:
        ref = None
    return None if ref is None else (float(ref["random"]), float(ref["optimal"]))


def normalize(returns: np.ndarray, ref: tuple[float, float]) -> np.ndarray:
    random, optimal = ref
    return (np.asarray(returns, np.float64) - random) / (optimal - random)


def final_and_auc(normalized: np.ndarray) -> tuple[float, float]:
    """A run's (final, auc) score from its normalized returns at its evaluation points, in step order."""
    return float(normalized[-1]), float(np.mean(normalized))


def interval(scores: np.ndarray, statistic, reps: int, seed: int = 0):
    """(point, low, high) of `statistic` of a (runs, tasks) matrix, with the 95% stratified-bootstrap
    interval; low/high are None with fewer than two runs (nothing to resample). A statistic may
    return a vector (a performance profile): then point, low and high are arrays."""
    scores = np.asarray(scores, np.float64)
    point = statistic(scores)
    if scores.shape[0] < 2:
        return point, None, None
    result = stats.bootstrap(tuple(scores.T), lambda *cols: statistic(np.stack(cols, axis=1)),
                             n_resamples=reps, paired=False, vectorized=False, method="percentile",
                             confidence_level=0.95, rng=np.random.default_rng(seed))
    return point, result.confidence_interval.low, result.confidence_interval.high


def aggregates(scores: np.ndarray, reps: int, seed: int = 0) -> dict[str, tuple]:
    """Every rliable aggregate of a (runs, tasks) matrix with its interval."""
    return {name: tuple(_plain(v) for v in interval(scores, fn, reps, seed)) for name, fn in AGGREGATES.items()}


def profile(scores: np.ndarray, taus: np.ndarray, reps: int, seed: int = 0):
    """The performance profile at `taus`: (fraction of scores above each tau, low band, high band)."""
    return interval(scores, lambda s: np.mean(s[..., None] > taus, axis=(0, 1)), reps, seed)


def mean_band(values: np.ndarray, reps: int, seed: int = 0):
    """(mean, low, high) over replicates (axis 0) with a percentile-bootstrap 95% band per column;
    low/high None with fewer than two replicates."""
    values = np.asarray(values, np.float64)
    point = values.mean(axis=0)
    if values.shape[0] < 2 or values.size == 0:
        return point, None, None
    result = stats.bootstrap((values,), np.mean, n_resamples=reps, axis=0, method="percentile",
                             rng=np.random.default_rng(seed))
    return point, result.confidence_interval.low, result.confidence_interval.high


def _plain(value):
    return None if value is None else float(value)
