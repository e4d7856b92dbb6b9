"""Bit-for-bit batching rests on numpy computing an element the same wherever it sits in an
array. This checks, on the machine at hand, every kind of operation the per-tick paths use."""

import numpy as np
import pytest

UNARY = {
    "sin": np.sin,
    "cos": np.cos,
    "tanh": np.tanh,
    "exp": np.exp,
    "sqrt": lambda x: np.sqrt(np.abs(x)),
    "log": lambda x: np.log(np.abs(x) + 1e-3),
    "remainder": lambda x: np.remainder(x, 2 * np.pi),
}
BINARY = {
    "complex-multiply": lambda a, b: (a + 1j * b) * (b - 1j * a),
    "divide": lambda a, b: a / (b + 61.0),
    "multiply": np.multiply,
}


def _slices():
    for start in (0, 1, 3, 7, 13):
        for length in (1, 2, 3, 5, 8, 9, 16, 17, 33, 64, 1000):
            yield slice(start, start + length)


@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_result_does_not_depend_on_position_or_length(name):
    x = np.random.default_rng(0).uniform(-60, 60, 4099)
    full = UNARY[name](x)
    for s in _slices():
        assert np.array_equal(UNARY[name](x[s].copy()), full[s])


@pytest.mark.parametrize("name", sorted(BINARY))
def test_binary_result_does_not_depend_on_position_or_length(name):
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-60, 60, (2, 4099))
    full = BINARY[name](a, b)
    for s in _slices():
        assert np.array_equal(BINARY[name](a[s].copy(), b[s].copy()), full[s])


def test_row_dot_products_do_not_depend_on_rows_or_alignment():
    base = np.random.default_rng(2).uniform(-1, 1, (4099, 10))
    full = np.einsum("ij,ij->i", base, base)
    for s in _slices():
        rows = base[s]
        raw = np.empty(rows.size + 1)  # an 8-byte-misaligned copy
        view = raw[1:].reshape(rows.shape)
        view[:] = rows
        assert np.array_equal(np.einsum("ij,ij->i", view, view), full[s])
        assert np.array_equal(np.einsum("ij,ij->i", rows.copy(), rows.copy()), full[s])
