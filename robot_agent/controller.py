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

from robot_agent import activation
from swarm_protocol.compiled import kernel

N_INPUTS = 8
N_OUTPUTS = 2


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
    """Evaluates K genomes (K, n_weights) on K input vectors (K, 8): one compiled loop over
    robots (`forward`), reading each robot's weights in place from its genome."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self._forward = _forward()  # compiled (or loaded) now, before the first tick

    @property
    def n_weights(self) -> int:
        return self.config.n_weights

    def act(
        self, genomes: np.ndarray, inputs: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Outputs (K, 2) in [-1, 1] for `inputs` (K, 8), into `out` if given.

        Each unit's weighted sum runs over its inputs in index order, then adds the bias
        (``tanh(w_0 x_0 + w_1 x_1 + ... + w_7 x_7 + b)``), robot by robot, and tanh is
        `robot_agent.activation`'s: a robot's outputs do not depend on how many robots share
        the batch, nor on the machine.
        """
        g = np.ascontiguousarray(genomes, dtype=np.float64)
        if g.ndim != 2 or g.shape[1] != self.n_weights:
            raise ValueError(f"genomes must have shape (K, {self.n_weights}), got {g.shape}")
        if out is None:
            out = np.empty((len(g), N_OUTPUTS))
        units = np.empty((len(g), self.config.hidden))
        self._forward(
            g, np.ascontiguousarray(inputs, dtype=np.float64), self.config.hidden, out, units
        )
        return out


# the compiled callee, which `kernel` puts here when `_forward` is compiled
tanh_rows = None


@kernel(
    "void(f8[:, ::1], f8[:, ::1], i8, f8[:, ::1], f8[:, ::1])",
    calls={"tanh_rows": activation._tanh_rows},
)
def _forward(genomes, inputs, hidden, out, units):
    """The MLP of every robot: hidden_i = tanh(sum_j W1[i, j] x_j + b1[i]), out_o = tanh(sum_i
    W2[o, i] hidden_i + b2[o]), with the genome layout of the module docstring; tanh is
    `activation`'s, over each layer of the whole batch at once, the hidden units in `units`
    (K, hidden)."""
    n_in = inputs.shape[1]
    b1, w2 = n_in * hidden, n_in * hidden + hidden
    b2 = w2 + hidden * 2
    for r in range(genomes.shape[0]):
        for i in range(hidden):
            pre = 0.0
            for j in range(n_in):
                pre += genomes[r, i * n_in + j] * inputs[r, j]
            units[r, i] = pre + genomes[r, b1 + i]
    tanh_rows(units)
    for r in range(genomes.shape[0]):
        acc0 = 0.0
        acc1 = 0.0
        for i in range(hidden):
            acc0 += genomes[r, w2 + i] * units[r, i]
            acc1 += genomes[r, w2 + hidden + i] * units[r, i]
        out[r, 0] = acc0 + genomes[r, b2]
        out[r, 1] = acc1 + genomes[r, b2 + 1]
    tanh_rows(out)
