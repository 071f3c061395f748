"""Where the filter's numerics hold: 60 s cruise runs of examples/two_uavs.toml with extreme noise and priors.

    python benchmarks/noise_limits.py sigma_range | sigma_bearing_deg | P0

The loader's checks are bypassed (model_construct, and the runner's re-validation of the scenario
as flown is switched off), so values beyond the limits are flown too.
Each line: the value, then the final position error, the filter's sigma, and the largest share of
gated measurements in a 10 s window, or the exception the run raised (numpy warnings are errors).
"""
from __future__ import annotations

import copy
import os
import sys
import warnings
from pathlib import Path

os.environ.setdefault("UAVTRACK_CODEGEN", "0")

import numpy as np  # noqa: E402

from uavtrack import load_scenario  # noqa: E402
from uavtrack.estimation.consistency import lost_target_step  # noqa: E402
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop  # noqa: E402
from uavtrack.sim.config.scenario import Scenario  # noqa: E402

Scenario.replace = lambda self, *args, **kwargs: self     # no re-validation of the scenario as flown

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
VALUES = {"sigma_range": [1e-300, 1e-150, 1e-100, 1e-30, 1e-12, 1e-6, 1e-3, 1e3, 1e9, 1e30, 1e100],
          "sigma_bearing_deg": [1e-300, 1e-100, 1e-30, 1e-12, 1e-9, 1e-6, 1e-2, 10.0, 179.0],
          "P0": [1e-12, 1e-8, 1e-4, 1.0, 1e4, 1e6, 1e8, 1e10, 1e12]}


def fly(what: str, value: float, compiled: bool) -> str:
    s = load_scenario(EXAMPLES / "two_uavs.toml")
    if what == "P0":
        filt = s.filter.model_construct(**{**dict(s.filter), "P0_diag": (value,) * 4})
        s = copy.copy(s)
        object.__setattr__(s, "filter", filt)
    else:
        sensor = s.sensor.model_construct(**{**dict(s.sensor), what: value})
        s = copy.copy(s)
        object.__setattr__(s, "uavs", tuple(u.__class__(**{**u.__dict__, "sensor": sensor}) for u in s.uavs))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            r = run_closed_loop(s, build_controller(s, "cruise"), duration=60.0, compiled_step=compiled)
    except Exception as err:   # noqa: BLE001 - the point is to see what breaks
        return f"{type(err).__name__}: {str(err)[:80]}"
    a = r.arrays
    e = np.hypot(*(a["target_estimate"][:, [0, 2]] - a["target_state"][:, [0, 2]]).T)
    P = a["target_covariance"][-1]
    _, share = lost_target_step(a["measurement_status"])
    return f"final error {e[-1]:.3g} m, sigma {np.sqrt(P[0, 0] + P[2, 2]):.3g} m, worst gated share {share:.2f}"


if __name__ == "__main__":
    what = sys.argv[1]
    for v in VALUES[what]:
        for compiled in ((True, False) if what != "P0" else (True,)):
            print(f"{what} = {v:g} ({'compiled' if compiled else 'numpy'} step): {fly(what, v, compiled)}")
