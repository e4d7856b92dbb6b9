"""Sums along the last axis in a fixed pairwise order, whatever the array's shape.

numpy's ``sum`` and ``einsum`` may pick their summation order from the array's shape and
memory layout, and BLAS kernels from the matrix size, so a robot's numbers could change with
the number of robots in the batch. These sums are built from elementwise adds only: a robot's
result is bit-for-bit the same alone or among a thousand.
"""

from __future__ import annotations

import numpy as np


def tree_sum(x: np.ndarray) -> np.ndarray:
    """Sum over the last axis: halves added pairwise, an odd last element added at the end."""
    while x.shape[-1] > 1:
        n = x.shape[-1]
        half = n // 2
        s = x[..., :half] + x[..., half : 2 * half]
        if n % 2:
            s[..., :1] += x[..., -1:]
        x = s
    return x[..., 0]
