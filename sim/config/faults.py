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
from typing import Any, Sequence

import numpy as np

from uavtrack.ocp.config import ConfigError, as_choice, as_float, as_int, check_keys

FAULT_KINDS = ("dropout", "outlier")

_DROPOUT_KEYS = ("kind", "uavs", "start", "end")
_OUTLIER_KEYS = ("kind", "uav", "time", "range_offset_sigma", "bearing_offset_sigma")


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
                out[o.uav, 1] = _wrap(out[o.uav, 1] + o.bearing_offset)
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


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi   # NaN stays NaN


def parse_faults(tables: Any, sensors: Sequence, Ts: float, duration: float) -> FaultSchedule:
    """Validate the scenario's ``fault`` array of tables.

    Parameters
    ----------
    tables : the raw ``fault`` value (a list of dicts).
    sensors : the UAVs' :class:`~estimation.sensors.SensorModel` (their number
        bounds the UAV indices; their sigmas scale the outlier offsets).
    Ts, duration : the scenario's sample time and duration (s); fault times
        must lie in ``[0, duration]``.

    Raises ConfigError naming ``[fault.<i>]`` (1-based) and the field.
    """
    if not isinstance(tables, list):
        raise ConfigError("fault must be an array of tables ([[fault]] entries)")
    n = len(sensors)
    dropouts: list[Dropout] = []
    outliers: list[Outlier] = []
    for i, tab in enumerate(tables):
        w = f"[fault.{i + 1}]"
        if not isinstance(tab, dict):
            raise ConfigError(f"{w} must be a table")
        if "kind" not in tab:
            raise ConfigError(f"{w} missing required key 'kind'; allowed kinds: {', '.join(FAULT_KINDS)}")
        kind = as_choice(tab["kind"], "kind", FAULT_KINDS, w)
        if kind == "dropout":
            check_keys(tab, w, required=_DROPOUT_KEYS)
            uavs = _parse_uav_list(tab["uavs"], n, w)
            start = _fault_time(tab["start"], "start", duration, w)
            end = _fault_time(tab["end"], "end", duration, w)
            if not end > start:
                raise ConfigError(f"{w} end = {tab['end']!r}: must be later than start = {tab['start']!r}")
            first, stop = _first_step_at_or_after(start, Ts), _first_step_at_or_after(end, Ts)
            if stop <= first:
                raise ConfigError(f"{w} start = {tab['start']!r}, end = {tab['end']!r}: the window contains "
                                  f"no measurement time (measurements are taken every Ts = {Ts:g} s)")
            dropouts.append(Dropout(uavs=uavs, start=start, end=end, first_step=first, stop_step=stop))
        else:
            check_keys(tab, w, required=("kind", "uav", "time"),
                       optional=("range_offset_sigma", "bearing_offset_sigma"))
            uav = as_int(tab["uav"], "uav", w, ge=1, le=n) - 1
            time = _fault_time(tab["time"], "time", duration, w)
            r_sig = as_float(tab.get("range_offset_sigma", 0.0), "range_offset_sigma", w)
            b_sig = as_float(tab.get("bearing_offset_sigma", 0.0), "bearing_offset_sigma", w)
            sensor = sensors[uav]
            if r_sig == 0.0 and b_sig == 0.0:
                raise ConfigError(f"{w} outlier with range_offset_sigma = bearing_offset_sigma = 0 "
                                  "changes nothing; give at least one non-zero offset")
            if r_sig != 0.0 and not sensor.has_range:
                raise ConfigError(f"{w} range_offset_sigma = {tab['range_offset_sigma']!r}: UAV {uav + 1}'s "
                                  f"sensor ({sensor.kind}) does not measure range")
            if b_sig != 0.0 and not sensor.has_bearing:
                raise ConfigError(f"{w} bearing_offset_sigma = {tab['bearing_offset_sigma']!r}: UAV {uav + 1}'s "
                                  f"sensor ({sensor.kind}) does not measure bearing")
            outliers.append(Outlier(uav=uav, step=int(round(time / Ts)),
                                    range_offset=r_sig * sensor.sigma_range,
                                    bearing_offset=b_sig * sensor.sigma_bearing))
    return FaultSchedule(dropouts=tuple(dropouts), outliers=tuple(outliers))


def _first_step_at_or_after(t: float, Ts: float) -> int:
    """Smallest k with ``k * Ts >= t`` (to 1e-9 Ts)."""
    return int(math.ceil(t / Ts - 1e-9))


def _fault_time(value: Any, name: str, duration: float, where: str) -> float:
    return as_float(value, name, where, ge=0, le=duration)


def _parse_uav_list(value: Any, n: int, where: str) -> tuple[int, ...]:
    if value == "all":
        return tuple(range(n))
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where} uavs = {value!r}: must be \"all\" or a non-empty list of "
                          f"UAV numbers 1..{n}")
    out = []
    for j, v in enumerate(value):
        k = as_int(v, f"uavs[{j}]", where, ge=1, le=n) - 1
        if k in out:
            raise ConfigError(f"{where} uavs = {value!r}: UAV {v} is listed twice")
        out.append(k)
    return tuple(out)
