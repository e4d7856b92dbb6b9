"""The entropy of a visit histogram: the paper's Eq. (1), natural log."""

from __future__ import annotations

import numpy as np

from swarm_protocol.compiled import kernel


def entropy(counts: np.ndarray) -> float:
    """``F = - sum_i p_i log p_i`` with ``p_i = n_i / sum_j n_j``; zero counts are ignored.

    Delarboulas, Schoenauer & Sebag (PPSN 2010), Eq. (1): the entropy of the sensori-motor
    states' visit counts. An empty histogram has entropy 0. One compiled loop (`_entropy`):
    the total of the counts is exact (integers), the sum of the terms is compensated
    (Neumaier's), in index order.
    """
    n = np.ascontiguousarray(counts, dtype=np.float64).reshape(-1)
    return _entropy()(n)


@kernel("f8(f8[::1])")
def _entropy(counts):
    total = 0.0
    for c in counts:
        if c > 0:
            total += c
    if total <= 0.0:
        return 0.0
    s = 0.0
    comp = 0.0  # Neumaier's compensation: what the running sum has lost
    for c in counts:
        if c > 0:
            p = c / total
            term = p * np.log(p)
            t = s + term
            if abs(s) >= abs(term):
                comp += (s - t) + term
            else:
                comp += (term - t) + s
            s = t
    return -(s + comp)
