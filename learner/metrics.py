"""Figures a constant predictor cannot pass: ROC-AUC, log-loss beside the base rate's, calibration.

Accuracy alone is a trap at success rates of 20-40%: a model that predicts failure everywhere
scores one minus the success rate. So every model is judged here by how it ranks grasps (AUC; a
constant scores 0.5), by its log-loss beside that of the base-rate predictor (the constant at the
success rate of the very episodes judged, the best any constant can do on them), and by how well
its probabilities are calibrated (expected calibration error). Intervals are 95% bootstrap
intervals over episodes; differences between two predictors on the same episodes are paired.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

EPS = 1e-6
BOOTSTRAP_ROUNDS = 400


def roc_auc(p: np.ndarray, y: np.ndarray) -> float:
    """Probability that a random success is scored above a random failure (ties count half)."""
    p, y = np.asarray(p, float), np.asarray(y, bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(p, kind="mergesort")
    ranks = np.empty(len(p), float)
    sorted_p = p[order]
    # Average ranks over ties (1-based), so that a constant predictor scores exactly 0.5.
    _, first, counts = np.unique(sorted_p, return_index=True, return_counts=True)
    avg = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def logloss(p: np.ndarray, y: np.ndarray) -> float:
    p = np.clip(np.asarray(p, float), EPS, 1 - EPS)
    y = np.asarray(y, float)
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p))) if len(y) else float("nan")


def base_rate_logloss(y: np.ndarray) -> float:
    """Log-loss of the constant predictor at the success rate of `y` itself."""
    y = np.asarray(y, float)
    return logloss(np.full(len(y), y.mean() if len(y) else 0.5), y)


def reliability(p: np.ndarray, y: np.ndarray, bins: int = 10) -> list[tuple[float, float, int]]:
    """(mean predicted, observed rate, count) per equal-width probability bin that has episodes."""
    p, y = np.asarray(p, float), np.asarray(y, float)
    which = np.minimum((p * bins).astype(int), bins - 1)
    return [
        (float(p[which == b].mean()), float(y[which == b].mean()), int((which == b).sum()))
        for b in range(bins)
        if (which == b).any()
    ]


def expected_calibration_error(p: np.ndarray, y: np.ndarray, bins: int = 10) -> float:
    """Count-weighted mean gap between predicted probability and observed rate over the bins."""
    n = len(p)
    return (
        float(sum(c * abs(mp - rate) for mp, rate, c in reliability(p, y, bins)) / n) if n else float("nan")
    )


@dataclass(frozen=True)
class Interval:
    value: float
    lo: float
    hi: float

    def __str__(self) -> str:
        return f"{self.value:.3f} [{self.lo:.3f}, {self.hi:.3f}]"


def bootstrap(
    stat: Callable[..., float], *arrays: np.ndarray, rounds: int = BOOTSTRAP_ROUNDS, seed: int = 0
) -> Interval:
    """`stat` on the arrays, with the 2.5-97.5 percentiles of it over episode resamples."""
    arrays = tuple(np.asarray(a) for a in arrays)
    n = len(arrays[0])
    value = stat(*arrays)
    if n < 2:
        return Interval(value, float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(rounds):
        rows = rng.integers(n, size=n)
        v = stat(*(a[rows] for a in arrays))
        if np.isfinite(v):
            draws.append(v)
    if not draws:
        return Interval(value, float("nan"), float("nan"))
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return Interval(float(value), float(lo), float(hi))


@dataclass(frozen=True)
class Scores:
    """What a set of predictions earns on the episodes it predicts, beside the base rate."""

    n: int
    positive_rate: float
    auc: Interval
    logloss: float
    base_logloss: float
    # Log-loss minus the base rate's, paired over the same episodes: below zero is better than a constant.
    logloss_gain: Interval
    ece: float
    accuracy: float
    majority_rate: float  # accuracy of always predicting the more common outcome

    def to_metrics(self, prefix: str = "heldout_") -> dict[str, float]:
        return {
            f"{prefix}n": float(self.n),
            f"{prefix}positive_rate": self.positive_rate,
            f"{prefix}auc": self.auc.value,
            f"{prefix}auc_lo": self.auc.lo,
            f"{prefix}auc_hi": self.auc.hi,
            f"{prefix}logloss": self.logloss,
            f"{prefix}base_logloss": self.base_logloss,
            f"{prefix}logloss_vs_base": self.logloss_gain.value,
            f"{prefix}logloss_vs_base_lo": self.logloss_gain.lo,
            f"{prefix}logloss_vs_base_hi": self.logloss_gain.hi,
            f"{prefix}ece": self.ece,
            f"{prefix}accuracy": self.accuracy,
            f"{prefix}majority_rate": self.majority_rate,
        }


def score(p: np.ndarray, y: np.ndarray, *, seed: int = 0) -> Scores:
    p, y = np.asarray(p, float), np.asarray(y, float)
    rate = float(y.mean()) if len(y) else float("nan")
    return Scores(
        n=len(y),
        positive_rate=rate,
        auc=bootstrap(roc_auc, p, y, seed=seed),
        logloss=logloss(p, y),
        base_logloss=base_rate_logloss(y),
        logloss_gain=bootstrap(lambda p, y: logloss(p, y) - base_rate_logloss(y), p, y, seed=seed),
        ece=expected_calibration_error(p, y),
        accuracy=float(((p >= 0.5) == (y >= 0.5)).mean()) if len(y) else float("nan"),
        majority_rate=max(rate, 1 - rate) if len(y) else float("nan"),
    )


def paired_logloss_difference(p_a: np.ndarray, p_b: np.ndarray, y: np.ndarray, *, seed: int = 0) -> Interval:
    """Log-loss of A minus log-loss of B on the same episodes: below zero, A is better."""
    return bootstrap(lambda a, b, y: logloss(a, y) - logloss(b, y), p_a, p_b, y, seed=seed)


def paired_auc_difference(p_a: np.ndarray, p_b: np.ndarray, y: np.ndarray, *, seed: int = 0) -> Interval:
    """AUC of A minus AUC of B on the same episodes: above zero, A ranks them better."""
    return bootstrap(lambda a, b, y: roc_auc(a, y) - roc_auc(b, y), p_a, p_b, y, seed=seed)
