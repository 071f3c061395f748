"""What shapes the NMPC's generated code: the problem-structure description behind its cache keys.

The compiled-code cache itself (where libraries live, their checks, the fast buffered calls) is
:mod:`uavtrack.core.compile_cache`, shared with the closed loop's compiled step. This module
describes a :class:`~uavtrack.ocp.problem.TrackingProblem` for it (:func:`problem_structure`) and
names the modules whose code writes the NMPC's expression graphs (:data:`GRAPH_SOURCES`).
"""
from __future__ import annotations

from typing import Callable, Iterable, Mapping, Sequence

import casadi as ca
import numpy as np

from ....core import compile_cache as _cache
from ....core.compile_cache import (BufferedCall, CFLAGS, cache_dir, cached_library, codegen_default,  # noqa: F401
                                    find_compiler, generate_c, log, warn_no_compiler)

# Modules whose code writes the expression graphs: a change in any of them changes the key.
GRAPH_SOURCES = ("ocp/backends/casadi/stage_model.py", "ocp/backends/casadi/condensed.py",
                 "ocp/backends/casadi/transcription.py", "ocp/uav_model.py", "estimation/sensors.py",
                 "estimation/mathns.py")


def structure_key(tag: str, structure: Mapping, sources: Sequence[str] = GRAPH_SOURCES) -> str:
    """:func:`uavtrack.core.compile_cache.structure_key`, by default over the NMPC's graph sources."""
    return _cache.structure_key(tag, structure, sources)


def cached_functions(tag: str, structure: Mapping, names: Sequence[str],
                     build: Callable[[], Iterable[ca.Function]], *, compile: bool = True,
                     what: str = "", sources: Sequence[str] = GRAPH_SOURCES) -> tuple[dict[str, ca.Function], bool]:
    """:func:`uavtrack.core.compile_cache.cached_functions`, by default over the NMPC's graph sources."""
    return _cache.cached_functions(tag, structure, names, build, compile=compile, what=what, sources=sources)


def problem_structure(problem) -> dict:
    """A JSON-able description of everything in a TrackingProblem that can shape generated code.

    The per-instance data (states, estimate, normalization) enter the functions as
    parameters and are not part of it; of ``[nmpc]``, every declared field that shapes the NLP
    (:meth:`~uavtrack.ocp.problem.NMPCSettings.problem_fields`: all but the time limit and the
    backend options).
    """
    s = problem.settings
    return {
        "Ts": problem.Ts,
        "uavs": [plain_settings(u) for u in problem.uavs],
        "sensors": [plain_settings(x) for x in problem.sensors],
        "F": np.asarray(problem.target_model.F).tolist(),
        "Q": np.asarray(problem.target_model.Q).tolist(),
        "settings": s.problem_fields(),
    }


def plain_settings(obj) -> dict:
    """Field values of a dataclass or pydantic model (with derived SI values where they exist)."""
    import dataclasses

    if dataclasses.is_dataclass(obj):
        out = dataclasses.asdict(obj)          # type: ignore[arg-type]  # an instance, as documented
    elif hasattr(obj, "model_dump"):
        out = obj.model_dump()
    else:
        out = dict(vars(obj))
    for name in ("sigma_bearing", "sigma_range", "min_range", "kind", "v0", "dv_max", "w_max", "tau_v", "tau_w"):
        if hasattr(obj, name) and name not in out:
            out[name] = getattr(obj, name)
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}
