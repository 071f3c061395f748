"""Compiled CasADi functions, built once per problem structure and machine, and their fast calls.

:func:`cached_functions` turns CasADi functions into C code compiled into a
shared library in the cache directory (``~/.cache/uavtrack/codegen``, or
``$UAVTRACK_CACHE/codegen``) and loads them from there. The library is named
by a key over everything that shapes the generated code: a description of
the problem structure given by the caller, the source of the modules that
write the expression graphs, the CasADi version and the compiler flags. A
second construction of the same structure (in this process or any later
one) loads the library without building the expression graphs at all.

While a library compiles, one line says so (logger ``uavtrack.codegen``,
shown on stderr without any logging setup). Without a C compiler the
functions run on CasADi's virtual machine, and one line says that instead.

:class:`BufferedCall` evaluates a function on preallocated numpy arrays
through CasADi's buffer interface: about 1 us of overhead per call instead
of the 30-100 us of a regular call with numpy arguments.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import casadi as ca
import numpy as np

log = logging.getLogger("uavtrack.codegen")

CFLAGS = ("-O1", "-fPIC", "-shared")
_PACKAGE_ROOT = Path(__file__).resolve().parents[3]
# Modules whose code writes the expression graphs: a change in any of them changes the key.
GRAPH_SOURCES = ("ocp/backends/casadi/stage_model.py", "ocp/backends/casadi/condensed.py",
                 "ocp/backends/casadi/transcription.py", "ocp/uav_model.py", "estimation/sensors.py",
                 "estimation/mathns.py")
_loaded: dict[Path, dict[str, ca.Function]] = {}
_warned_no_compiler = False


def codegen_default() -> bool:
    """Whether backends compile their functions unless told otherwise: yes, unless the environment
    variable ``UAVTRACK_CODEGEN`` is ``0``, ``false``, ``no`` or ``off``."""
    return os.environ.get("UAVTRACK_CODEGEN", "1").strip().lower() not in ("0", "false", "no", "off")


def warn_no_compiler() -> None:
    """Say once per process that compiled code is not available."""
    global _warned_no_compiler
    if not _warned_no_compiler:
        log.warning("uavtrack: no C compiler found (gcc, cc or $CC); the solver functions run uncompiled, "
                    "which is slower")
        _warned_no_compiler = True


def cache_dir() -> Path:
    """Where compiled libraries live: ``$UAVTRACK_CACHE/codegen`` or ``~/.cache/uavtrack/codegen``."""
    root = os.environ.get("UAVTRACK_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "uavtrack") / "codegen"


def find_compiler() -> str | None:
    """The C compiler to use (``$CC``, else gcc, else cc), or None if there is none on PATH."""
    cc = os.environ.get("CC")
    if cc is not None:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def _source_digest(sources: Sequence[str] = GRAPH_SOURCES) -> str:
    h = hashlib.sha256()
    for rel in sources:
        path = _PACKAGE_ROOT / rel
        if not path.is_file():         # installed layout: sources sit inside the package
            path = Path(__file__).resolve().parents[2] / rel
        h.update(rel.encode())
        h.update(path.read_bytes() if path.is_file() else b"?")
    return h.hexdigest()


def structure_key(tag: str, structure: Mapping, sources: Sequence[str] = GRAPH_SOURCES) -> str:
    """The cache key of one set of functions (hex, 20 characters); ``sources``: the modules (paths
    relative to the package root) whose code writes their graphs."""
    blob = json.dumps({"tag": tag, "structure": structure, "casadi": ca.__version__, "cflags": CFLAGS,
                       "sources": _source_digest(sources)}, sort_keys=True, default=_json_default)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def problem_structure(problem) -> dict:
    """A JSON-able description of everything in a TrackingProblem that can shape generated code.

    The per-instance data (states, estimate, normalization) enter the functions as
    parameters and are not part of it; ``time_limit`` and the backend options are left out.
    """
    s = problem.settings
    return {
        "Ts": problem.Ts,
        "uavs": [_plain(u) for u in problem.uavs],
        "sensors": [_plain(x) for x in problem.sensors],
        "F": np.asarray(problem.target_model.F).tolist(),
        "Q": np.asarray(problem.target_model.Q).tolist(),
        "settings": {k: getattr(s, k) for k in ("horizon", "stage_span", "objective", "objective_scale",
                                               "smoothing", "min_standoff", "min_separation", "state_bounds")},
    }


def _plain(obj) -> dict:
    """Field values of a dataclass or pydantic model (with derived SI values where they exist)."""
    import dataclasses

    if dataclasses.is_dataclass(obj):
        out = dataclasses.asdict(obj)
    elif hasattr(obj, "model_dump"):
        out = obj.model_dump()
    else:
        out = dict(vars(obj))
    for name in ("sigma_bearing", "sigma_range", "min_range", "kind", "v0", "dv_max", "w_max", "tau_v", "tau_w"):
        if hasattr(obj, name) and name not in out:
            out[name] = getattr(obj, name)
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return repr(obj)


def cached_functions(tag: str, structure: Mapping, names: Sequence[str],
                     build: Callable[[], Iterable[ca.Function]], *, compile: bool = True,
                     what: str = "", sources: Sequence[str] = GRAPH_SOURCES) -> tuple[dict[str, ca.Function], bool]:
    """The functions ``names`` as compiled code from the cache, building and compiling them if needed.

    tag : short name of the function set (file name prefix), e.g. ``"rti"``.
    structure : JSON-able description of everything that shapes the functions' code.
    build : returns the CasADi functions (called only when the library is not cached,
        or when compiled code is off or impossible).
    compile : False: always run ``build()`` and evaluate on CasADi's virtual machine.
    what : words for the log line, e.g. ``"the RTI functions of a 2-UAV problem"``.
    sources : the modules whose code writes the graphs (default: the NMPC's, :data:`GRAPH_SOURCES`).

    Returns ``(functions by name, compiled)``.
    """
    if not compile:
        return _by_name(build(), names), False
    lib = cache_dir() / f"{tag}_{structure_key(tag, structure, sources)}.so"
    if lib in _loaded:
        return _loaded[lib], True
    if not lib.exists():
        compiler = find_compiler()
        if compiler is None:
            warn_no_compiler()
            return _by_name(build(), names), False
        functions = list(build())
        log.warning(f"uavtrack: compiling {what or tag} (once per machine and problem structure) ...")
        _compile(functions, lib, compiler)
    loaded = {name: ca.external(name, str(lib)) for name in names}
    _loaded[lib] = loaded
    return loaded, True


def _by_name(functions: Iterable[ca.Function], names: Sequence[str]) -> dict[str, ca.Function]:
    out = {f.name(): f for f in functions}
    missing = [n for n in names if n not in out]
    if missing:
        raise ValueError(f"build() did not return the functions {missing}")
    return {n: out[n] for n in names}


def _compile(functions: Sequence[ca.Function], lib: Path, compiler: str) -> None:
    """Generate C for ``functions`` and compile it into ``lib`` (atomically)."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("functions.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        compile_source(Path(tmp, "functions.c"), lib, compiler)


def compile_source(source: Path, lib: Path, compiler: str) -> None:
    """Compile one generated C file into the shared library ``lib`` (written atomically)."""
    from ....core.errors import ConfigError

    lib.parent.mkdir(parents=True, exist_ok=True)
    part = lib.with_name(f".{lib.name}.{os.getpid()}.part")
    run = subprocess.run([compiler, *CFLAGS, str(source), "-o", str(part), "-lm"], capture_output=True, text=True)
    if run.returncode != 0:
        part.unlink(missing_ok=True)
        raise ConfigError(f"compiling {lib.name} failed: {(run.stderr.strip().splitlines() or ['?'])[-1]}")
    os.replace(part, lib)


class BufferedCall:
    """Evaluate a CasADi function on preallocated numpy arrays (no per-call conversions).

    ``inputs`` / ``outputs`` are numpy arrays matching the function's inputs and
    outputs in size (dense matrices Fortran-ordered); the caller writes the inputs
    in place and calls the object, which fills the outputs in place.
    """

    def __init__(self, f: ca.Function, inputs: Sequence[np.ndarray], outputs: Sequence[np.ndarray]):
        if len(inputs) != f.n_in() or len(outputs) != f.n_out():
            raise ValueError(f"{f.name()}: needs {f.n_in()} inputs and {f.n_out()} outputs")
        for k, a in enumerate(inputs):
            _check_buffer(f.name(), f"input {k}", a, f.nnz_in(k))
        for k, a in enumerate(outputs):
            _check_buffer(f.name(), f"output {k}", a, f.nnz_out(k))
        self.function = f
        self.inputs, self.outputs = list(inputs), list(outputs)
        self._buf, self._eval = f.buffer()
        for k, a in enumerate(self.inputs):
            self._buf.set_arg(k, memoryview(a.reshape(-1, order="A")))
        for k, a in enumerate(self.outputs):
            self._buf.set_res(k, memoryview(a.reshape(-1, order="A")))

    def __call__(self) -> int:
        """Evaluate; returns CasADi's status flag (0: success)."""
        self._eval()
        return self._buf.ret()

    def stats(self) -> dict:
        """The function's statistics of the last evaluation through this buffer."""
        return self._buf.stats()


def _check_buffer(name: str, what: str, a: np.ndarray, size: int) -> None:
    if a.dtype != np.float64 or a.size != size or not (a.flags.f_contiguous or a.flags.c_contiguous):
        raise ValueError(f"{name}: {what} must be a contiguous float64 array of {size} entries")
    if a.ndim > 1 and not a.flags.f_contiguous:
        raise ValueError(f"{name}: {what} must be Fortran-ordered (CasADi stores matrices by column)")
