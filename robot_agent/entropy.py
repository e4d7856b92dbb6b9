"""The entropy of a visit histogram: the paper's Eq. (1), natural log."""

from __future__ import annotations

import math

import numpy as np


def entropy(counts: np.ndarray) -> float:
    """``F = - sum_i p_i log p_i`` with ``p_i = n_i / sum_j n_j``; zero counts are ignored.

    Delarboulas, Schoenauer & Sebag (PPSN 2010), Eq. (1): the entropy of the sensori-motor
    states' visit counts. An empty histogram has entropy 0.
    """
    n = np.asarray(counts, dtype=np.float64)
    n = n[n > 0]
    total = float(n.sum()) if n.size else 0.0
    if total <= 0:
        return 0.0
    p = n / total
    return float(-math.fsum(p * np.log(p)))
