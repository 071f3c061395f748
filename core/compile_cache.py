"""The compiled-code cache: CasADi functions built once per structure and machine, checked on every load.

:func:`cached_functions` turns CasADi functions into C code compiled into a shared library in
the cache directory and loads them from there; :func:`cached_library` does the same for any
generated C file (a solver's NLP). A library is named by a key over everything that shapes its
code (:func:`structure_key`: a description of the structure, the source of the modules that
write the expression graphs, the CasADi version and the compiler flags), so a later process
loads it without building any expression graph.

Where: ``$UAVTRACK_CACHE/codegen``, else ``uavtrack/codegen`` in the user cache directory
(``$XDG_CACHE_HOME``, by default ``~/.cache``, on Linux; the platform's own elsewhere).

A library heals. Beside every ``NAME.so`` lies ``NAME.json``, its record: the key it was built
for and the SHA-256 of its bytes. A library whose record is missing or does not match (a
truncated or overwritten file, one copied in from another structure) is rebuilt, with one line
saying so. When the cache cannot be written (a read-only directory, ``$UAVTRACK_CACHE`` naming
a file, a full disk) or the library's place is taken by something that is not a file, the
functions run uncompiled on CasADi's virtual machine, with one line saying so. The cache never
deletes what it did not write: only files it checked as its own are replaced.

Builders in several processes at once are safe: a build holds an exclusive ``flock`` on
``NAME.lock``, writes to a private temporary file and renames it into place; a reader checks
the record under a shared lock.

:func:`cache_entries` lists what the cache holds, :func:`clear_cache` removes it (only libraries
whose record says the cache wrote them, and their record and lock), and :func:`planning`
tells what a build would compile without compiling it (``uavtrack cache info|warm|clear``,
``uavtrack bench``).

Every message goes to the logger ``uavtrack.codegen`` (shown on stderr without any logging
setup). :class:`BufferedCall` evaluates a function on preallocated numpy arrays through CasADi's
buffer interface: about 1 us of overhead per call instead of the 30-100 us of a regular call.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Mapping, Sequence

import casadi as ca
import numpy as np

log = logging.getLogger("uavtrack.codegen")

CFLAGS = ("-O1", "-fPIC", "-shared")
CACHE_ENV = "UAVTRACK_CACHE"
RECORD_VERSION = 1
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
_loaded: dict[Path, dict[str, ca.Function]] = {}
_warned: set[str] = set()
_warned_no_compiler = False
_planned: list[tuple[str, str]] | None = None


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


def _warn_once(key: str, line: str) -> None:
    if key not in _warned:
        _warned.add(key)
        log.warning(line)


def cache_root() -> Path:
    """``$UAVTRACK_CACHE``, else ``uavtrack`` in the user cache directory (``$XDG_CACHE_HOME`` on Linux)."""
    root = os.environ.get(CACHE_ENV, "").strip()
    if root:
        return Path(root)
    try:
        import platformdirs
        return Path(platformdirs.user_cache_dir("uavtrack", appauthor=False))
    except ImportError:   # the XDG rule itself
        xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
        return (Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache") / "uavtrack"


def cache_dir() -> Path:
    """Where compiled libraries live: ``cache_root() / "codegen"``."""
    return cache_root() / "codegen"


def find_compiler() -> str | None:
    """The C compiler to use (``$CC``, else gcc, else cc), or None if there is none on PATH."""
    cc = os.environ.get("CC")
    if cc is not None:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def _source_digest(sources: Sequence[str]) -> str:
    h = hashlib.sha256()
    for rel in sources:
        path = _PACKAGE_ROOT / rel
        h.update(rel.encode())
        h.update(path.read_bytes() if path.is_file() else b"?")
    return h.hexdigest()


def structure_key(tag: str, structure: Mapping, sources: Sequence[str]) -> str:
    """The cache key of one set of functions (hex, 20 characters); ``sources``: the modules (paths
    relative to the package root) whose code writes their graphs."""
    blob = json.dumps({"tag": tag, "structure": structure, "casadi": getattr(ca, "__version__", "?"), "cflags": CFLAGS,
                       "sources": _source_digest(sources)}, sort_keys=True, default=_json_default)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return repr(obj)


# ------------------------------------------------------------- one library
def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _record_path(lib: Path) -> Path:
    return lib.with_suffix(".json")


def library_problem(lib: Path, key: str) -> str | None:
    """Why the cached ``lib`` cannot be loaded for ``key`` (missing, damaged, foreign), or None if it is sound."""
    if not lib.exists() and not lib.is_symlink():
        return "missing"
    if lib.is_symlink() or not lib.is_file():
        return "not a regular file"
    try:
        record = json.loads(_record_path(lib).read_text())
    except FileNotFoundError:
        return "has no record of what it was built for"
    except (OSError, ValueError, UnicodeDecodeError):
        return "its record is damaged"
    if not isinstance(record, dict) or record.get("version") != RECORD_VERSION:
        return "its record is damaged"
    if record.get("key") != key:
        return "was built for another structure"
    try:
        if _digest(lib) != record.get("sha256"):
            return "is damaged (its checksum differs from the one recorded when it was built)"
    except OSError as err:
        return f"cannot be read ({err.strerror or err})"
    return None


@contextlib.contextmanager
def _flock(lib: Path, exclusive: bool) -> Iterator[None]:
    """A lock on ``lib``'s lock file (shared or exclusive); a no-op where none can be made."""
    try:
        import fcntl
        fd = os.open(lib.with_suffix(".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)


class WouldCompile(Exception):
    """Raised inside :func:`planning` where a library would be compiled; ``str(err)``: what."""


@contextlib.contextmanager
def planning() -> Iterator[list[tuple[str, str]]]:
    """Inside, a library that is not cached is not compiled: its ``(tag, what)`` is added to the
    yielded list and :class:`WouldCompile` stops the build that asked for it. Libraries already
    cached load as usual."""
    global _planned
    outer, _planned = _planned, []
    try:
        yield _planned
    finally:
        _planned = outer


class CacheUnusable(Exception):
    """The cache cannot hold this library; ``str(err)`` is why (one line)."""


def cached_library(tag: str, key: str, generate: Callable[[Path], Path], what: str = "") -> Path | None:
    """The path of a sound compiled library ``<tag>_<key>.so``, building it if needed; None if the
    functions must run uncompiled (no compiler, or an unusable cache; one line says which).

    ``generate(directory)`` writes the C source into ``directory`` and returns its path; it is
    called only when the library has to be built.
    """
    lib = cache_dir() / f"{tag}_{key}.so"
    problem = library_problem(lib, key)
    if problem is None:
        return lib
    if problem == "not a regular file":
        _warn_once(str(lib), f"uavtrack: the compiled-code cache entry {lib} is not a regular file; "
                             "the functions run uncompiled (remove it to compile them again)")
        return None
    compiler = find_compiler()
    if compiler is None:
        warn_no_compiler()
        return None
    if _planned is not None:
        _planned.append((tag, what or tag))
        raise WouldCompile(what or tag)
    try:
        _make_cache_dir(lib.parent)
        with _flock(lib, exclusive=True):
            problem = library_problem(lib, key)          # another process may have built it meanwhile
            if problem is None:
                return lib
            if problem == "not a regular file":
                raise CacheUnusable(f"{lib} is not a regular file")
            if problem != "missing":
                log.warning(f"uavtrack: the cached library {lib.name} {problem}; compiling {what or tag} again ...")
            else:
                log.warning(f"uavtrack: compiling {what or tag} (once per machine and problem structure) ...")
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                source = generate(Path(tmp))
                compile_source(source, lib, compiler, key, tag=tag, what=what or tag, started=t0)
    except (OSError, CacheUnusable) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        _warn_once(str(lib.parent), f"uavtrack: the compiled-code cache {lib.parent} cannot be used ({reason}); "
                                    f"the functions run uncompiled, which is slower (set {CACHE_ENV} to a "
                                    "writable directory)")
        return None
    return lib


def _make_cache_dir(directory: Path) -> None:
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise CacheUnusable(f"{directory} or a folder above it is not a directory") from None
    if not directory.is_dir():
        raise CacheUnusable(f"{directory} is not a directory")


def compile_source(source: Path, lib: Path, compiler: str, key: str, tag: str = "", what: str = "",
                   started: float | None = None) -> None:
    """Compile one generated C file into the shared library ``lib`` with its record (both atomically).

    The record also keeps ``tag``, ``what`` (the log line's words) and the seconds the build took
    (``build_s``, from ``started``, a :func:`time.perf_counter` reading, to the end of the compile).

    ConfigError if the compiler fails; OSError if the cache cannot be written.
    """
    from .errors import ConfigError

    lib.parent.mkdir(parents=True, exist_ok=True)
    part = lib.with_name(f".{lib.name}.{os.getpid()}.part")
    record_part = lib.with_name(f".{lib.stem}.{os.getpid()}.json.part")
    try:
        run = subprocess.run([compiler, *CFLAGS, str(source), "-o", str(part), "-lm"], capture_output=True,
                             text=True)
        if run.returncode != 0:
            if not part.exists():
                last = (run.stderr.strip().splitlines() or ["?"])[-1]
                if "No space" in run.stderr or "Read-only" in run.stderr or "Permission denied" in run.stderr:
                    raise OSError(0, last)
            raise ConfigError(f"compiling {lib.name} failed: {(run.stderr.strip().splitlines() or ['?'])[-1]}")
        record = {"version": RECORD_VERSION, "key": key, "sha256": _digest(part), "casadi": getattr(ca, "__version__", "?")}
        if tag:
            record.update(tag=tag, what=what or tag)
        if started is not None:
            record["build_s"] = round(time.perf_counter() - started, 3)
        record_part.write_text(json.dumps(record, sort_keys=True) + "\n")
        os.replace(part, lib)
        os.replace(record_part, _record_path(lib))
    finally:
        part.unlink(missing_ok=True)
        record_part.unlink(missing_ok=True)


# ------------------------------------------------------------- the whole cache
@dataclass(frozen=True)
class CacheEntry:
    """One library in the cache: ``path`` (``NAME.so``), its record (None: there is none, or it is
    unreadable), its size in bytes, and ``problem``: why it would not be loaded (None: sound)."""

    path: Path
    record: dict | None
    size: int
    problem: str | None

    @property
    def ours(self) -> bool:
        """Whether the cache wrote this library: its record is the cache's, for the key in its
        name, and its bytes are those the record holds the checksum of."""
        return self.record is not None and self.problem is None

    @property
    def tag(self) -> str:
        return (self.record or {}).get("tag") or self.path.stem.rsplit("_", 1)[0]


def _record_of(lib: Path) -> dict | None:
    try:
        record = json.loads(_record_path(lib).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return record if isinstance(record, dict) and record.get("version") == RECORD_VERSION else None


def cache_entries(directory: Path | None = None) -> list[CacheEntry]:
    """The libraries (``*.so``) in the cache directory, by name; empty if there is none."""
    directory = cache_dir() if directory is None else directory
    if not directory.is_dir():
        return []
    out = []
    for lib in sorted(directory.glob("*.so")):
        record = _record_of(lib)
        key = lib.stem.rsplit("_", 1)[-1]
        problem = library_problem(lib, key)
        size = lib.lstat().st_size if lib.exists() or lib.is_symlink() else 0
        out.append(CacheEntry(lib, record, size, problem))
    return out


def clear_cache(directory: Path | None = None) -> tuple[list[Path], list[Path]]:
    """Remove what the cache wrote: every sound library (see :attr:`CacheEntry.ours`), its record and
    its lock file, each under the library's exclusive lock; then the directory if it is empty.

    Returns ``(removed, kept)``: the files removed, and the files left because the cache cannot tell
    it wrote them (a library without a sound record, a record or lock without its library, anything
    else). Nothing outside the cache directory is touched and no link is followed.
    """
    directory = cache_dir() if directory is None else directory
    removed: list[Path] = []
    if not directory.is_dir() or directory.is_symlink():
        return removed, []
    for entry in cache_entries(directory):
        if not entry.ours:
            continue
        lib = entry.path
        with _flock(lib, exclusive=True):
            if library_problem(lib, lib.stem.rsplit("_", 1)[-1]) is not None:   # changed meanwhile
                continue
            for path in (lib, _record_path(lib)):
                path.unlink()
                removed.append(path)
        lock = lib.with_suffix(".lock")
        if lock.is_file() and not lock.is_symlink() and lock.stat().st_size == 0:
            lock.unlink()
            removed.append(lock)
    kept = sorted(p for p in directory.iterdir())
    if not kept:
        with contextlib.suppress(OSError):
            directory.rmdir()
    return removed, kept


def _load(lib: Path, names: Sequence[str]) -> dict[str, ca.Function] | None:
    """The functions ``names`` of a checked library, or None if CasADi cannot load them."""
    try:
        with _flock(lib, exclusive=False):
            return {name: ca.external(name, str(lib)) for name in names}
    except RuntimeError as err:
        text = str(err).strip().splitlines()
        _warn_once(str(lib), f"uavtrack: the cached library {lib.name} cannot be loaded "
                             f"({text[-1] if text else 'unknown error'}); the functions run uncompiled")
        return None


def cached_functions(tag: str, structure: Mapping, names: Sequence[str],
                     build: Callable[[], Iterable[ca.Function]], *, compile: bool = True,
                     what: str = "", sources: Sequence[str] = ()) -> tuple[dict[str, ca.Function], bool]:
    """The functions ``names`` as compiled code from the cache, building and compiling them if needed.

    tag : short name of the function set (file name prefix), e.g. ``"rti"``.
    structure : JSON-able description of everything that shapes the functions' code.
    build : returns the CasADi functions (called only when the library is not cached,
        or when compiled code is off or impossible).
    compile : False: always run ``build()`` and evaluate on CasADi's virtual machine.
    what : words for the log line, e.g. ``"the RTI functions of a 2-UAV problem"``.
    sources : the modules whose code writes the graphs (paths relative to the package root).

    Returns ``(functions by name, compiled)``.
    """
    if not compile:
        return _by_name(build(), names), False
    key = structure_key(tag, structure, sources)
    lib = cache_dir() / f"{tag}_{key}.so"
    if lib in _loaded:
        return _loaded[lib], True
    built: list[ca.Function] = []

    def generate(directory: Path) -> Path:
        built.extend(build())
        return generate_c(built, directory)

    path = cached_library(tag, key, generate, what)
    loaded = _load(path, names) if path is not None else None
    if loaded is None:
        return _by_name(built or build(), names), False
    _loaded[lib] = loaded
    return loaded, True


def generate_c(functions: Sequence[ca.Function], directory: Path, name: str = "functions.c") -> Path:
    """Write the C code of ``functions`` to ``directory / name``; returns its path."""
    cg = ca.CodeGenerator(name, {"with_header": False})
    for f in functions:
        cg.add(f)
    cwd = os.getcwd()
    try:
        os.chdir(directory)
        cg.generate()
    finally:
        os.chdir(cwd)
    return directory / name


def _by_name(functions: Iterable[ca.Function], names: Sequence[str]) -> dict[str, ca.Function]:
    out = {f.name(): f for f in functions}
    missing = [n for n in names if n not in out]
    if missing:
        raise ValueError(f"build() did not return the functions {missing}")
    return {n: out[n] for n in names}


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
            self._buf.set_arg(k, memoryview(a.reshape(-1, order="A")))  # type: ignore[call-arg, arg-type]
        for k, a in enumerate(self.outputs):
            self._buf.set_res(k, memoryview(a.reshape(-1, order="A")))  # type: ignore[call-arg, arg-type]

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
