"""Short seeded runs of every controller reproduce the stored golden arrays.

The stored arrays were produced before the package was reorganized and are reproduced bit for
bit on the machine that made them. The tolerances admit only what another CPU or BLAS build may
change: the last bits of the filter's arithmetic (relative 1e-9) and, for the NMPC backends, the
solvers' own convergence tolerance (commands agree to 1e-6 of their bound range, states to
1e-6 relative), far below what any change of the models, the objective or the controller logic
produces.
"""
from __future__ import annotations

import numpy as np
import pytest

from tests.golden.cases import COMPARED, GOLDEN_FILE, cases, fly

NMPC = ("ipopt", "fatrop", "sqpmethod", "gradient")


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN_FILE, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("name", list(cases()))
def test_a_short_seeded_run_reproduces_its_golden_arrays(golden, name):
    got = fly(name)
    solver = any(name.endswith(b) for b in NMPC)
    rtol = 1e-6 if solver else 1e-9
    for key in COMPARED:
        expected = golden[f"{name}__{key}"]
        if expected.dtype.kind in "biu":
            np.testing.assert_array_equal(got[key], expected, err_msg=f"{name}: {key}")
        else:
            np.testing.assert_allclose(got[key], expected, rtol=rtol, atol=rtol * np.nanmax(np.abs(expected)),
                                       err_msg=f"{name}: {key}")
