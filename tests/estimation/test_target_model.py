"""The NCV target model of eq. (4)-(5): F, G and Q written out by hand."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.target_model import (POSITION_INDEX, TargetModel, noise_gain, process_noise,
                                              transition_matrix)

# Ts = 0.5 s, q = 0.01 (m/s^2)^2, the paper's values: Ts^2 = 0.25, Ts^3 / 2 = 0.0625, Ts^4 / 4 = 0.015625.
F_HALF = np.array([[1.0, 0.5, 0.0, 0.0],
                   [0.0, 1.0, 0.0, 0.0],
                   [0.0, 0.0, 1.0, 0.5],
                   [0.0, 0.0, 0.0, 1.0]])
G_HALF = np.array([[0.125, 0.0],
                   [0.5, 0.0],
                   [0.0, 0.125],
                   [0.0, 0.5]])
Q_HALF = np.array([[1.5625e-4, 6.25e-4, 0.0, 0.0],      # q [[Ts^4/4, Ts^3/2], [Ts^3/2, Ts^2]] per axis
                   [6.25e-4, 2.5e-3, 0.0, 0.0],
                   [0.0, 0.0, 1.5625e-4, 6.25e-4],
                   [0.0, 0.0, 6.25e-4, 2.5e-3]])


def test_transition_gain_and_process_noise_are_eq_5_at_the_papers_sample_time():
    model = TargetModel(Ts=0.5, q=0.01)
    np.testing.assert_array_equal(transition_matrix(0.5), F_HALF)
    np.testing.assert_array_equal(model.F, F_HALF)
    np.testing.assert_array_equal(noise_gain(0.5), G_HALF)
    np.testing.assert_array_equal(model.G, G_HALF)
    # Q's entries are exact binary fractions times q: a few ulps of q at most.
    np.testing.assert_allclose(process_noise(0.5, 0.01), Q_HALF, rtol=4 * np.finfo(float).eps, atol=0)
    np.testing.assert_allclose(model.Q, Q_HALF, rtol=4 * np.finfo(float).eps, atol=0)


@pytest.mark.parametrize("Ts, q", [(2.0, 0.5), (0.1, 3.0), (1.0, 1.0)])
def test_process_noise_is_q_times_the_per_axis_block(Ts, q):
    block = q * np.array([[Ts**4 / 4, Ts**3 / 2], [Ts**3 / 2, Ts**2]])
    Q = TargetModel(Ts=Ts, q=q).Q
    np.testing.assert_allclose(Q[:2, :2], block, rtol=8 * np.finfo(float).eps, atol=0)
    np.testing.assert_allclose(Q[2:, 2:], block, rtol=8 * np.finfo(float).eps, atol=0)
    assert np.all(Q[:2, 2:] == 0.0) and np.all(Q[2:, :2] == 0.0)    # the axes are independent
    # rank 2: the noise enters through the accelerations only
    assert np.linalg.matrix_rank(Q) == 2


def test_step_moves_the_target_by_its_velocity_and_the_noise_by_G():
    model = TargetModel(Ts=0.5, q=0.01)
    x = np.array([1000.0, 8.0, -200.0, -3.0])
    np.testing.assert_array_equal(model.step(x), [1004.0, 8.0, -201.5, -3.0])
    # w = (0.2, -0.4) m/s^2: position += Ts^2/2 w, velocity += Ts w
    np.testing.assert_allclose(model.step(x, np.array([0.2, -0.4])),
                               [1004.0 + 0.025, 8.1, -201.5 - 0.05, -3.2], rtol=0, atol=1e-12)


def test_position_components_are_x_and_y():
    assert POSITION_INDEX == (0, 2)


def test_the_model_is_immutable_and_hands_out_copies_of_its_matrices():
    import dataclasses
    model = TargetModel(Ts=0.5, q=0.01)
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.q = 1.0
    assert hash(model) == hash(TargetModel(Ts=0.5, q=0.01))     # usable as a cache key
    F, G = model.F, model.G
    F[0, 1] = 99.0
    G[0, 0] = 99.0
    np.testing.assert_array_equal(model.F, [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]])
    np.testing.assert_array_equal(model.G, [[0.125, 0], [0.5, 0], [0, 0.125], [0, 0.5]])
    np.testing.assert_array_equal(model.step(np.array([0.0, 1.0, 0.0, 2.0])), [0.5, 1.0, 1.0, 2.0])
