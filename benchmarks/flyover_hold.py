"""How long a single fly-over keeps sqrt(Pxx + Pyy) <= eps: the argument for the deadline's hold time.

    python benchmarks/flyover_hold.py [T_S]          # default T = 1200 s

The paper's scenario (examples/two_uavs.toml: ship at 8.5 m/s, range-bearing sensors, q of the
file) with the team in the geometry the NMPC holds: UAV 2 stays 100 km from the ship, its line of
sight 90 deg from UAV 1's. UAV 1 flies straight over the ship at 110 m/s (the top speed of eq. 2),
passing 300 m abeam of it at time T (the fly-over), or the same approach and then circles the ship
at 300 m from T on (the hold). The filter's covariance along each flight is the EIF's at the true
track (the PCRB recursion, estimation/pcrb.py, which the EIF equals when linearized at the truth).
Printed per eps: the first time sigma_p <= eps, and how long after T it stays <= eps.
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import uavtrack
from uavtrack.estimation.pcrb import pcrb_along_run

T = float(sys.argv[1]) if len(sys.argv) > 1 else 1200.0
s = uavtrack.load_scenario("examples/two_uavs.toml")
Ts, K = s.Ts, s.steps
t = np.arange(K + 1) * Ts
x0 = s.target.initial_state
truth = np.stack([x0[0] + x0[1] * t, np.full_like(t, x0[1]), x0[2] + x0[3] * t, np.full_like(t, x0[3])], 1)
ship = truth[:, [0, 2]]
v, abeam, radius = 110.0, 300.0, 300.0
rel = np.radians(-135.0)                      # UAV 1 comes in from the UAVs' side of the ship
u = np.array([np.cos(rel), np.sin(rel)])      # ship -> UAV 1 direction of approach
n = np.array([-u[1], u[0]])
uav2 = ship + 1e5 * n                          # UAV 2: 100 km out, 90 deg from UAV 1's line of sight


def flight(circle: bool) -> np.ndarray:
    p = ship + abeam * n - np.outer((t - T) * v, u)      # straight through, closest at t = T
    if circle:
        phase = (t - T) * v / radius
        ring = ship + radius * np.stack([np.cos(phase), np.sin(phase)], 1) @ np.stack([n, -u])
        p = np.where((t >= T)[:, None], ring, p)
    X = np.zeros((K + 1, 2, 5))
    X[:, 0, :2], X[:, 1, :2] = p, uav2
    return X


for name, circle in (("fly-over", False), ("hold (circle)", True)):
    sig = pcrb_along_run(truth, flight(circle), s.sensors, s.target_model, s.prior_covariance).position_sigma
    print(f"{name}: sigma_p at T - 60 s {sig[int((T - 60) / Ts)]:.2f} m, at T {sig[int(T / Ts)]:.2f} m, "
          f"at T + 60 s {sig[int((T + 60) / Ts)]:.2f} m, at T + 300 s {sig[min(K, int((T + 300) / Ts))]:.2f} m")
    for eps in (2.0, 3.0, 4.0, 5.0, 6.0):
        below = sig <= eps
        first = np.flatnonzero(below)
        after = np.flatnonzero(~below[int(T / Ts):])
        kept = (after[0] * Ts if after.size else (K - int(T / Ts)) * Ts)
        print(f"  eps {eps:.0f} m: first reached {t[first[0]]:.0f} s; kept after T for "
              f"{kept:.1f} s{'' if after.size else ' (to the end of the run)'}" if first.size else
              f"  eps {eps:.0f} m: never reached")
