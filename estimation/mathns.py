"""One model definition for two worlds: numpy arrays and CasADi symbols.

Every model in this toolkit (UAV kinematics, target motion, sensors) is
written once, as scalar arithmetic on the *components* of its inputs. The
functions here pick the right primitive (``sqrt``, ``atan2``, stacking) for
the type of those components, so the numpy simulator and the CasADi
optimizer evaluate the very same expressions and cannot drift apart.

Numpy inputs broadcast: a state of shape ``(..., 5)`` yields components of
shape ``(...)``. CasADi inputs are column vectors (``SX``/``MX``/``DM``) and
yield scalar expressions.
"""
from __future__ import annotations

from types import SimpleNamespace

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def is_symbolic(*values) -> bool:
    """True if any argument is a CasADi matrix type."""
    return any(isinstance(v, _CASADI_TYPES) for v in values)


def components(vector, size: int) -> list:
    """Split ``vector`` into its ``size`` leading-axis-last components.

    numpy: ``vector[..., i]``; CasADi: ``vector[i]``.
    """
    if is_symbolic(vector):
        if vector.numel() != size:
            raise ValueError(f"expected a vector of {size} entries, got shape {vector.shape}")
        return [vector[i] for i in range(size)]
    arr = np.asarray(vector, dtype=float)
    if arr.shape[-1] != size:
        raise ValueError(f"expected last axis of length {size}, got shape {arr.shape}")
    return [arr[..., i] for i in range(size)]


def _np_stack(items):
    items = np.broadcast_arrays(*[np.asarray(i, dtype=float) for i in items])
    return np.stack(items, axis=-1)


def _np_matrix(rows):
    flat = [np.asarray(v, dtype=float) for row in rows for v in row]
    flat = np.broadcast_arrays(*flat)
    n_rows, n_cols = len(rows), len(rows[0])
    return np.stack(flat, axis=-1).reshape(flat[0].shape + (n_rows, n_cols))


def _ca_matrix(rows):
    return ca.vertcat(*[ca.horzcat(*row) for row in rows])


NUMPY = SimpleNamespace(
    sqrt=np.sqrt, sin=np.sin, cos=np.cos, atan2=np.arctan2, fmax=np.maximum, tanh=np.tanh,
    stack=_np_stack, matrix=_np_matrix,
)
CASADI = SimpleNamespace(
    sqrt=ca.sqrt, sin=ca.sin, cos=ca.cos, atan2=ca.atan2, fmax=ca.fmax, tanh=ca.tanh,
    stack=lambda items: ca.vertcat(*items), matrix=_ca_matrix,
)


def namespace(*values) -> SimpleNamespace:
    """The primitive set (numpy or CasADi) that fits the given values."""
    for v in values:
        if isinstance(v, _CASADI_TYPES):
            return CASADI
    return NUMPY
