"""The shared numpy/CasADi primitives of estimation.mathns: splitting, stacking, matrices, dispatch."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.mathns import CASADI, NUMPY, components, is_symbolic, namespace


@pytest.mark.parametrize("size", [3, 5])
def test_components_refuse_a_vector_of_another_length_either_way(size):
    """A vector one entry short or one too long is refused, numpy and CasADi alike."""
    with pytest.raises(ValueError, match=f"length {4}"):
        components(np.zeros(size), 4)
    with pytest.raises(ValueError, match="4 entries"):
        components(ca.SX.sym("v", size), 4)


def test_components_split_along_the_last_axis():
    batch = np.arange(12.0).reshape(3, 4)
    parts = components(batch, 4)
    assert len(parts) == 4
    np.testing.assert_array_equal(parts[2], [2.0, 6.0, 10.0])
    sym = components(ca.SX.sym("v", 4), 4)
    assert len(sym) == 4 and all(s.numel() == 1 for s in sym)


def test_matrix_keeps_the_batch_shape_in_front():
    m = NUMPY.matrix([[np.array([1.0, 2.0]), 0.0], [3.0, np.array([4.0, 5.0])]])
    assert m.shape == (2, 2, 2)
    np.testing.assert_array_equal(m[1], [[2.0, 0.0], [3.0, 5.0]])


def test_a_one_by_one_matrix_is_a_matrix():
    np.testing.assert_array_equal(NUMPY.matrix([[7.0]]), [[7.0]])
    assert NUMPY.matrix([[np.array([1.0, 2.0, 3.0])]]).shape == (3, 1, 1)


def test_stack_broadcasts_scalars_against_arrays():
    s = NUMPY.stack([1.0, np.array([2.0, 3.0])])
    np.testing.assert_array_equal(s, [[1.0, 2.0], [1.0, 3.0]])


def test_namespace_follows_the_arguments():
    assert namespace(np.zeros(2), 1.0) is NUMPY
    assert namespace(np.zeros(2), ca.SX.sym("x")) is CASADI
    assert namespace(ca.DM(1.0)) is CASADI
    assert is_symbolic(1.0, ca.MX.sym("y")) and not is_symbolic(1.0, np.ones(3))
