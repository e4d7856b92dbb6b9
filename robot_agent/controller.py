"""The controller: an MLP with 8 inputs (the IR readings), 10 tanh hidden units and 2 tanh
outputs, with biases: 8*10 + 10 + 10*2 + 2 = 112 weights (the paper's section 4).

Genome layout (row-major, the order `OnePlusOneES` mutates): ``W1`` (10 x 8), ``b1`` (10),
``W2`` (2 x 10), ``b2`` (2). Output 0 maps to translation = out * max translation (units/step),
output 1 to rotation = out * max rotation (degrees/step). The weights are passed in: the ES
owns the genome, the controller only evaluates it, for K robots at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_INPUTS = 8
N_OUTPUTS = 2


def dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of two (n, d) arrays.

    ``einsum("ij,ij->i")`` sums each row in an order that depends only on d (checked, for the
    machine at hand, by tests/test_numpy_determinism.py), so a robot's numbers do not depend
    on how many robots share the batch. The controllers rest on it.
    """
    return np.einsum("ij,ij->i", a, b)


@dataclass(frozen=True)
class ControllerConfig:
    hidden: int = 10

    def __post_init__(self) -> None:
        if self.hidden < 1:
            raise ValueError(f"hidden must be >= 1, got {self.hidden}")

    @property
    def n_weights(self) -> int:
        h = self.hidden
        return N_INPUTS * h + h + h * N_OUTPUTS + N_OUTPUTS


class MLPController:
    """Evaluates K genomes (K, n_weights) on K input vectors (K, 8) in one pass."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        h = self.config.hidden
        self._cuts = np.cumsum([N_INPUTS * h, h, h * N_OUTPUTS, N_OUTPUTS])

    @property
    def n_weights(self) -> int:
        return self.config.n_weights

    def unpack(self, genomes: np.ndarray) -> tuple[np.ndarray, ...]:
        """The layers of K genomes: W1 (K*h, 8), b1 (K, h), W2 (K*2, h), b2 (K, 2) (copies)."""
        g = np.asarray(genomes, dtype=np.float64)
        if g.ndim != 2 or g.shape[1] != self.n_weights:
            raise ValueError(f"genomes must have shape (K, {self.n_weights}), got {g.shape}")
        h, k = self.config.hidden, g.shape[0]
        w1, b1, w2, b2, _ = np.split(g, self._cuts, axis=1)
        return (
            np.ascontiguousarray(w1).reshape(k * h, N_INPUTS),
            b1.copy(),
            np.ascontiguousarray(w2).reshape(k * N_OUTPUTS, h),
            b2.copy(),
        )

    def act(self, layers: tuple[np.ndarray, ...], inputs: np.ndarray) -> np.ndarray:
        """Outputs (K, 2) in [-1, 1] for `inputs` (K, 8), with `layers` from `unpack`.

        Each unit's weighted sum is a row dot product (`dot_rows`), whose result does not
        depend on how many robots share the batch.
        """
        w1, b1, w2, b2 = layers
        k, h = b1.shape
        pre = dot_rows(w1, np.asarray(inputs).repeat(h, axis=0)).reshape(k, h)
        hidden = np.tanh(pre + b1)
        out = dot_rows(w2, hidden.repeat(N_OUTPUTS, axis=0)).reshape(k, N_OUTPUTS)
        return np.tanh(out + b2)
