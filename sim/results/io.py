"""Files on disk: atomic writes with one file mode, byte-reproducible npz files without pickles.

Every file the toolkit writes goes through :func:`atomic_write_bytes` (or the text/JSON
variants): it is written to a temporary file in the same directory and renamed into place, so
an interrupted write never leaves a half-written file under the final name. Files get mode 0644
and directories made here 0755, whatever the process umask would give a temporary file.
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import UavtrackError

FILE_MODE = 0o644
DIR_MODE = 0o755
MAX_HEADER_BYTES = 1 << 16
"""npy headers longer than this are refused (a forged header must not exhaust memory)."""


class StorageError(UavtrackError, ValueError):
    """A file cannot be written or read. ``str(err)`` is one line."""


def make_dirs(path: Path) -> list[Path]:
    """``mkdir -p`` with mode 0755 for the directories created.

    Returns the directories this call created, outermost first (one that another process
    created meanwhile is not counted). If a mkdir fails, the ones already made are removed
    again (each only if still empty) and the OSError propagates.
    """
    path = Path(path)
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    created: list[Path] = []
    try:
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:
                continue
            created.append(d)
            d.chmod(DIR_MODE)
    except OSError:
        remove_empty_dirs(created)
        raise
    return created


def remove_empty_dirs(created: list[Path]) -> None:
    """Remove directories made by :func:`make_dirs`, innermost first, each only if it is empty."""
    for d in reversed(created):
        try:
            os.rmdir(d)
        except OSError:
            break


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + rename), mode 0644."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def strict_json(obj: Any, **kwargs: Any) -> str:
    """JSON text that is valid JSON: NaN and infinities become null; numpy scalars and arrays become numbers and lists."""
    return json.dumps(_jsonable(obj), allow_nan=False, **kwargs)


def atomic_write_json(path: Path, obj: Any) -> Path:
    """``obj`` as indented, sorted, strict JSON (see :func:`strict_json`), written atomically."""
    return atomic_write_text(path, strict_json(obj, indent=2, sort_keys=True) + "\n")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot store {type(obj).__name__} in a JSON file")


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An uncompressed .npz with fixed zip timestamps (identical bytes for identical arrays); no pickles."""
    buf_zip = io.BytesIO()
    with zipfile.ZipFile(buf_zip, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise StorageError(f"array {name!r} has dtype object; refusing to pickle")
            buf = io.BytesIO()
            np.lib.format.write_array(buf, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = FILE_MODE << 16
            zf.writestr(info, buf.getvalue())
    return buf_zip.getvalue()


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """:func:`npz_bytes` written atomically to ``path``."""
    return atomic_write_bytes(path, npz_bytes(arrays))


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an .npz file (no pickles; headers capped); StorageError naming the file if it is damaged."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            out = {}
            for info in zf.infolist():
                name = info.filename
                if not name.endswith(".npy"):
                    raise StorageError(f"{path}: member {name!r} is not an array")
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, fortran, dtype = read_header(fh, max_header_size=MAX_HEADER_BYTES)
                    if dtype.hasobject:
                        raise StorageError(f"{path}: array {name[:-4]!r} holds Python objects; refusing to unpickle")
                    count = math.prod(int(d) for d in shape)   # Python ints: a forged shape cannot overflow
                    if count * dtype.itemsize > info.file_size:
                        raise StorageError(f"{path}: array {name[:-4]!r} claims shape {shape}, larger than its data")
                    data = fh.read(count * dtype.itemsize)
                    arr = np.frombuffer(data, dtype=dtype, count=count)
                    arr = arr.reshape(shape, order="F" if fortran else "C").copy()
                out[name[:-4]] = arr
            return out
    except FileNotFoundError:
        raise StorageError(f"{path}: file is missing") from None
    except StorageError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as err:
        raise StorageError(f"{path}: cannot be read (truncated or corrupt: {str(err).splitlines()[0] if str(err) else type(err).__name__})") from None
