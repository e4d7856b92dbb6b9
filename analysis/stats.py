"""The statistics of a claim: Mann-Whitney U, Holm's correction, Vargha-Delaney A12.

- Mann-Whitney U (scipy.stats.mannwhitneyu), two-sided: does one fitness's per-run p(l) tend to
  be larger than another's? With 11 runs a side, scipy's exact distribution is used when there
  are no ties.
- Holm (1979), "A simple sequentially rejective multiple test procedure", Scand. J. Statist.
  6(2): 65-70: the step-down correction of the m p-values of one claim's comparisons. With
  p-values sorted ascending, the adjusted ``p_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))``.
- Vargha & Delaney (2000), "A critique and improvement of the CL common language effect size
  statistics of McGraw and Wong", J. Educ. Behav. Statist. 25(2): 101-132: ``A12 = P(X > Y) +
  P(X = Y) / 2``, the chance that a run of the subject beats a run of the other; 0.5 is no
  effect. Their thresholds: 0.56 small, 0.64 medium, 0.71 large (and 1 - those below 0.5), so
  ``A12 >= 0.44`` is "worse by a small effect at most".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

ALPHA = 0.05
NOT_WORSE_A12 = 0.44  # a "not worse" claim tolerates at most a small effect the wrong way


def mann_whitney(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided Mann-Whitney U p-value; 1 when every value is equal (no evidence), NaN with
    fewer than 2 values a side."""
    if len(a) < 2 or len(b) < 2:
        return math.nan
    if np.ptp(np.concatenate([np.asarray(a, float), np.asarray(b, float)])) == 0:
        return 1.0
    from scipy.stats import mannwhitneyu  # here: scipy.stats takes ~2 s to import, and every
    # `python -m experiments` command (the launcher's too) imports this module

    return float(mannwhitneyu(a, b, alternative="two-sided").pvalue)


def a12(a: Sequence[float], b: Sequence[float]) -> float:
    """Vargha-Delaney A12: P(a > b) + P(a = b) / 2 over every pair (NaN if either is empty)."""
    x, y = np.asarray(a, float)[:, None], np.asarray(b, float)[None, :]
    if x.size == 0 or y.size == 0:
        return math.nan
    return float(((x > y).sum() + 0.5 * (x == y).sum()) / (x.size * y.size))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given (NaN stays NaN, and does not
    count as a test)."""
    p = np.asarray(pvalues, dtype=float)
    out = np.full(len(p), math.nan)
    valid = np.flatnonzero(~np.isnan(p))
    m = len(valid)
    running = 0.0
    for rank, i in enumerate(valid[np.argsort(p[valid], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()


def holds(kind: str, p_holm: float, effect: float) -> bool:
    """Whether one comparison supports its claim: *greater* / *less*, the subject is
    significantly higher / lower (Holm-adjusted p < 0.05, A12 on that side of 0.5); *not
    worse*, it is not significantly lower and A12 >= 0.44."""
    if math.isnan(p_holm) or math.isnan(effect):
        return False
    significant = p_holm < ALPHA
    if kind == "greater":
        return significant and effect > 0.5
    if kind == "less":
        return significant and effect < 0.5
    if kind == "not_worse":
        return not (significant and effect < 0.5) and effect >= NOT_WORSE_A12
    raise ValueError(f"unknown claim kind {kind!r}")
