"""The 8-10-2 tanh MLP: weight count and layout, hand-computed outputs, batching."""

import numpy as np

from robot_agent.activation import tanh
from robot_agent.controller import ControllerConfig, MLPController


def test_the_paper_controller_has_112_weights():
    assert MLPController().n_weights == 112 == 8 * 10 + 10 + 10 * 2 + 2
    assert ControllerConfig(hidden=3).n_weights == 8 * 3 + 3 + 3 * 2 + 2


def test_output_biases_alone_give_tanh_of_the_bias():
    c = MLPController()
    g = np.zeros((1, 112))
    g[0, -2:] = [0.5, -2.0]  # b2
    out = c.act(g, np.random.default_rng(0).random((1, 8)))
    assert np.array_equal(out, tanh([[0.5, -2.0]]))


def test_hand_computed_forward_pass_follows_the_genome_layout():
    c = MLPController(ControllerConfig(hidden=2))
    w1 = np.zeros((2, 8))
    w1[0, 3] = 1.0  # hidden 0 reads input 3
    w1[1, 0] = -0.5  # hidden 1 reads input 0
    b1 = np.array([0.1, 0.2])
    w2 = np.array([[1.0, 0.0], [0.5, 0.5]])
    b2 = np.array([0.0, -0.1])
    g = np.concatenate([w1.ravel(), b1, w2.ravel(), b2])[None]
    x = np.array([[0.4, 0, 0, 0.8, 0, 0, 0, 0]])
    h = tanh([0.8 + 0.1, -0.5 * 0.4 + 0.2])
    expected = tanh([h[0], 0.5 * h[0] + 0.5 * h[1] - 0.1])
    assert np.allclose(c.act(g, x)[0], expected, rtol=0, atol=1e-15)
    assert np.allclose(expected, np.tanh([np.tanh(0.9), 0.5 * np.tanh(0.9) - 0.1]), atol=1e-15)


def test_a_robot_computes_the_same_alone_or_in_a_batch():
    c = MLPController()
    rng = np.random.default_rng(1)
    g = rng.normal(0, 1, (300, 112))
    x = rng.random((300, 8))
    batch = c.act(g, x)
    for k in (0, 1, 7, 150, 299):
        alone = c.act(g[k : k + 1], x[k : k + 1])
        assert np.array_equal(alone[0], batch[k])
    assert np.all(np.abs(batch) <= 1)
