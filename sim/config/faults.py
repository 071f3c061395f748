"""Scheduled sensor faults: declared in a scenario, injected by the plant.

A scenario may list faults as an array of tables::

    [[fault]]                 # UAV 1 loses its sensor from t = 100 s to t = 160 s
    kind = "dropout"
    uavs = [1]                # 1-based UAV numbers, or "all"
    start = 100.0             # s, first measurement time lost (inclusive)
    end = 160.0               # s, measurements stop being lost here (exclusive)

    [[fault]]                 # one wild range reading of UAV 1 at t = 50 s
    kind = "outlier"
    uav = 1                   # 1-based UAV number
    time = 50.0               # s; hits the measurement at step round(time / Ts)
    range_offset_sigma = 50.0     # added to the range, in units of sigma_range
    bearing_offset_sigma = 0.0    # added to the bearing, in units of sigma_bearing

Faults are applied *after* the plant has made all of its random draws for a
step, so a fault changes exactly the measurements it names and nothing else:
the target track, the noise of every other measurement and the random
dropouts are the same draws with and without it (paired comparisons stay
paired).

A dropout at step k is a whole row of NaN in the measurement array, which
the filter records as ``MeasurementStatus.MISSING``; an outlier is an
ordinary-looking number that the filter must catch with its innovation gate
(``MeasurementStatus.GATED``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...estimation.geometry import wrap_angle
from .tables import DropoutFault, OutlierFault


@dataclass(frozen=True)
class Dropout:
    """Sensors of ``uavs`` (0-based indices) deliver nothing for ``start <= t < end`` (s).

    In steps: the measurements ``first_step <= k < stop_step`` are lost,
    where ``k * Ts`` is compared with the times to 1e-9 Ts, so that float
    round-off in ``k * Ts`` never moves a boundary by a step.
    """

    uavs: tuple[int, ...]
    start: float
    end: float
    first_step: int
    stop_step: int

    def active(self, step: int) -> bool:
        return self.first_step <= step < self.stop_step


@dataclass(frozen=True)
class Outlier:
    """One corrupted measurement of UAV ``uav`` (0-based) at step ``step``.

    ``range_offset`` (m) and ``bearing_offset`` (rad) are added to the noisy
    measurement (the bearing is wrapped again afterwards).
    """

    uav: int
    step: int
    range_offset: float
    bearing_offset: float


@dataclass(frozen=True)
class FaultSchedule:
    """All faults of one scenario; empty by default (no faults)."""

    dropouts: tuple[Dropout, ...] = ()
    outliers: tuple[Outlier, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.dropouts or self.outliers)

    def apply(self, step: int, z: np.ndarray) -> np.ndarray:
        """Inject the faults of step ``step`` (time ``step * Ts``) into measurements ``z`` (n, 2).

        Returns a new array; ``z`` is not modified. Outliers are added first,
        then dropouts blank whole rows, so an outlier inside a dropout is lost
        with the rest of that measurement.
        """
        out = np.array(z, dtype=float, copy=True)
        for o in self.outliers:
            if o.step == step:
                out[o.uav, 0] += o.range_offset
                out[o.uav, 1] = wrap_angle(out[o.uav, 1] + o.bearing_offset)
        for d in self.dropouts:
            if d.active(step):
                out[list(d.uavs), :] = np.nan
        return out

    def dropped(self, step: int, n_uavs: int) -> np.ndarray:
        """(n,) bool: which UAVs' sensors are out by schedule at step ``step``."""
        mask = np.zeros(n_uavs, dtype=bool)
        for d in self.dropouts:
            if d.active(step):
                mask[list(d.uavs)] = True
        return mask


def build_schedule(tables: Sequence[DropoutFault | OutlierFault], sensors: Sequence, Ts: float,
                   duration: float) -> tuple[FaultSchedule, list[str]]:
    """The schedule of validated ``[[fault]]`` tables, and the problems that need the rest of the scenario.

    Parameters
    ----------
    tables : the scenario's fault tables (see :mod:`uavtrack.sim.config.tables`).
    sensors : the UAVs' :class:`~uavtrack.estimation.sensors.SensorModel` (their number bounds the
        UAV numbers; their sigmas scale the outlier offsets).
    Ts, duration : the scenario's sample time and duration (s); fault times must lie in
        ``[0, duration]``.

    Returns the schedule and one line per problem, naming ``[fault.<i>]`` (1-based) and the field.
    """
    n = len(sensors)
    dropouts: list[Dropout] = []
    outliers: list[Outlier] = []
    bad: list[str] = []
    for i, f in enumerate(tables):
        w = f"[fault.{i + 1}]"
        times = ("start", "end") if f.kind == "dropout" else ("time",)
        late = [t for t in times if getattr(f, t) > duration]
        for t in late:
            bad.append(f"{w} {t} = {getattr(f, t)!r}: must be a finite number >= 0 and <= {duration:g} "
                       "(the scenario's duration)")
        numbers = list(range(1, n + 1)) if f.kind == "dropout" and f.uavs == "all" else \
            (list(f.uavs) if f.kind == "dropout" else [f.uav])
        wrong = [(j, k) for j, k in enumerate(numbers) if k > n]
        for j, k in wrong:
            key = f"uavs[{j}]" if f.kind == "dropout" else "uav"
            bad.append(f"{w} {key} = {k!r}: must be an integer >= 1 and <= {n} (the number of UAVs)")
        if late or wrong:
            continue
        if f.kind == "dropout":
            first, stop = _first_step_at_or_after(f.start, Ts), _first_step_at_or_after(f.end, Ts)
            if stop <= first:
                bad.append(f"{w} start = {f.start!r}, end = {f.end!r}: the window contains no measurement "
                           f"time (measurements are taken every Ts = {Ts:g} s)")
                continue
            dropouts.append(Dropout(uavs=tuple(k - 1 for k in numbers), start=f.start, end=f.end,
                                    first_step=first, stop_step=stop))
        else:
            sensor = sensors[f.uav - 1]
            if f.range_offset_sigma != 0.0 and not sensor.has_range:
                bad.append(f"{w} range_offset_sigma = {f.range_offset_sigma!r}: UAV {f.uav}'s sensor "
                           f"({sensor.kind}) does not measure range")
                continue
            if f.bearing_offset_sigma != 0.0 and not sensor.has_bearing:
                bad.append(f"{w} bearing_offset_sigma = {f.bearing_offset_sigma!r}: UAV {f.uav}'s sensor "
                           f"({sensor.kind}) does not measure bearing")
                continue
            outliers.append(Outlier(uav=f.uav - 1, step=int(round(f.time / Ts)),
                                    range_offset=f.range_offset_sigma * sensor.sigma_range,
                                    bearing_offset=f.bearing_offset_sigma * sensor.sigma_bearing))
    return FaultSchedule(dropouts=tuple(dropouts), outliers=tuple(outliers)), bad


def _first_step_at_or_after(t: float, Ts: float) -> int:
    """Smallest k with ``k * Ts >= t`` (to 1e-9 Ts)."""
    return int(math.ceil(t / Ts - 1e-9))
