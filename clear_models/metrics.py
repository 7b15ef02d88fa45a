"""Held-out figures shared by the networks' evaluations (numpy, no torch)."""

from __future__ import annotations

import numpy as np


def confusion(truth: np.ndarray, predicted: np.ndarray, classes: int) -> np.ndarray:
    """(classes, classes) counts, rows = truth."""
    out = np.zeros((classes, classes), np.int64)
    np.add.at(out, (np.asarray(truth), np.asarray(predicted)), 1)
    return out


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two (N,) arrays (average ranks for ties); NaN when either is constant."""
    from scipy.stats import spearmanr

    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def auc(truth: np.ndarray, score: np.ndarray) -> float:
    """ROC AUC of ``score`` for the binary ``truth`` (the Mann–Whitney statistic, ties counted half);
    NaN when one class is absent."""
    from scipy.stats import rankdata

    truth, score = np.asarray(truth, bool).ravel(), np.asarray(score, np.float64).ravel()
    positives, negatives = int(truth.sum()), int((~truth).sum())
    if not positives or not negatives:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[truth].sum() - positives * (positives + 1) / 2) / (positives * negatives))
