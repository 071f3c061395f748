"""Files on disk: atomic writes with one file mode, byte-reproducible npz files without pickles.

Every file the toolkit writes goes through :func:`atomic_write_bytes` (or the text/JSON
variants): it is written to a temporary file in the same directory and renamed into place, so
an interrupted write never leaves a half-written file under the final name. Files get mode 0644
and directories made here 0755, whatever the process umask would give a temporary file.
"""
from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import struct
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


class WriteError(StorageError):
    """The environment refused a write (a full disk or quota, a read-only file system, no permission):
    not the user's mistake in the request (the command line exits 1). ``str(err)`` is one line."""


ENVIRONMENT_ERRNOS = frozenset({errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.EIO,
                                errno.EFBIG})
"""Errors the environment causes (disk, quota, permissions); the command line reports any that
escapes a writer in one line with exit status 1."""


def write_error(err: OSError, path: Path | str, what: str = "") -> WriteError:
    """One line for an OSError met while writing ``what`` to ``path``: ``PATH: cannot write the report:
    No space left on device (ENOSPC); nothing was written``."""
    name = errno.errorcode.get(err.errno or 0)
    reason = err.strerror or str(err) or type(err).__name__
    return WriteError(f"{path}: cannot write{' ' + what if what else ''}: {reason}{f' ({name})' if name else ''}; "
                      "nothing was written")


def probe_writable(directory: Path | str, what: str = "") -> None:
    """WriteError unless a file can be created in ``directory`` or, if it does not exist yet, in the
    nearest directory above it that does (the file is removed again)."""
    d = Path(directory).absolute()
    while not d.exists() and d.parent != d:
        d = d.parent
    try:
        fd, tmp = tempfile.mkstemp(prefix=".uavtrack-probe-", dir=d)
    except OSError as err:
        raise write_error(err, d, what) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def write_files(dest: Path | str, files: dict[str, bytes], what: str = "") -> list[Path]:
    """Write every file of ``files`` (name -> bytes) into ``dest``, all or nothing.

    ``dest`` and missing parents are created (mode 0755). Every file is first written beside its
    final name, then all are renamed into place. When a write fails (WriteError, one line),
    the temporary files and the directories this call created are removed again; files that
    were there before stay as they were.
    """
    dest = Path(dest)
    try:
        created = make_dirs(dest)
    except OSError as err:
        raise write_error(err, dest, what) from None
    temps: list[tuple[str, Path]] = []
    try:
        try:
            for name, data in files.items():
                fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.tmp-", dir=dest)
                temps.append((name, Path(tmp_name)))
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                os.chmod(tmp_name, FILE_MODE)
            for name, tmp in temps:
                os.replace(tmp, dest / name)
        except OSError as err:
            raise write_error(err, dest, what) from None
    except BaseException:
        for _, tmp in temps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        remove_empty_dirs(created)
        raise
    return [dest / name for name in files]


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
    """Write ``data`` to ``path`` atomically (temporary file + rename), mode 0644; WriteError (one line)
    if the environment refuses, with nothing left behind."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    except OSError as err:
        raise write_error(err, path) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError):
            raise write_error(err, path) from None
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


_LOCAL_HEADER = struct.Struct("<4s5H3L2H")     # a zip member's local header (30 bytes)


def _check_local_header(path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> None:
    """The member's local header agrees with the central directory on its CRC and sizes.

    ``zipfile`` reads a member with the directory's sizes and checks the CRC of the data only,
    so damage to a local header's CRC or size fields would otherwise pass unnoticed. Sizes that a
    data descriptor or ZIP64 carries instead are not compared."""
    fp = zf.fp
    assert fp is not None
    fp.seek(info.header_offset)
    raw = fp.read(_LOCAL_HEADER.size)
    if len(raw) != _LOCAL_HEADER.size:
        raise StorageError(f"{path}: cannot be read (truncated or corrupt: member {info.filename!r} has no header)")
    sig, _, flags, _, _, _, crc, csize, usize, _, _ = _LOCAL_HEADER.unpack(raw)
    if sig != b"PK\x03\x04":
        raise StorageError(f"{path}: cannot be read (truncated or corrupt: bad header of member {info.filename!r})")
    if flags & 0x08:                       # sizes and CRC in a data descriptor after the data
        return
    if (crc != info.CRC or (csize != 0xFFFFFFFF and csize != info.compress_size)
            or (usize != 0xFFFFFFFF and usize != info.file_size)):
        raise StorageError(f"{path}: cannot be read (truncated or corrupt: the header of member {info.filename!r} "
                           "disagrees with the zip directory)")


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
                _check_local_header(path, zf, info)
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
