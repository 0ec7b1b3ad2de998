"""Reading and writing the project's JSON files (pattern.json, frame.json, camera.json, ...)
in one way.

Reading is bounded: a regular file only (a FIFO or a device is refused before it is
opened for reading), at most ``MAX_JSON_BYTES``, nesting at most ``MAX_JSON_DEPTH`` deep
(checked before the parser runs, so a 100k-deep file is one line, not a RecursionError).
Writing is atomic: a temporary file in the same folder, flushed and fsync'ed, then
``os.replace`` - a reader (or a crash) sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tempfile
from pathlib import Path

from .errors import SpiralposError

__all__ = [
    "read_json_object",
    "json_safe",
    "loads_bounded",
    "write_atomic",
    "write_json_atomic",
    "check_regular_file",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
]

MAX_JSON_BYTES = 16 * 1024 * 1024
MAX_JSON_DEPTH = 64


def _depth_ok(text: str, max_depth: int) -> bool:
    """True if no bracket nests deeper than ``max_depth`` (strings skipped)."""
    depth = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            if depth > max_depth:
                return False
        elif ch in "]}":
            depth -= 1
    return True


def loads_bounded(text: str, *, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH):
    """``json.loads`` with a size and a nesting bound; ValueError (one line) beyond them.

    Parameters
    ----------
    text : str
        The JSON text.
    max_bytes : int
        The longest text accepted, characters.
    max_depth : int
        The deepest nesting of arrays and objects accepted.

    Returns
    -------
    object
        The decoded value.

    Raises
    ------
    ValueError
        Too long, nested too deep, or not JSON.
    """
    if len(text) > max_bytes:
        raise ValueError(f"more than {max_bytes} bytes of JSON")
    if ("[" in text or "{" in text) and not _depth_ok(text, max_depth):
        raise ValueError(f"JSON nested more than {max_depth} deep")
    try:
        return json.loads(text)
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise ValueError("JSON nested too deep") from None


def check_regular_file(
    path, what: str, error: type[SpiralposError] = SpiralposError, max_bytes: int | None = None
) -> Path:
    """``path`` if it is a regular file (no FIFO, device, folder) of at most ``max_bytes``.

    Parameters
    ----------
    path : str or PathLike
        The file.
    what : str
        What the file should be, for the message, e.g. ``"pattern.json"``.
    error : SpiralposError subclass
        Raised when it is not.
    max_bytes : int, optional
        The largest size accepted, bytes (None: any).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    SpiralposError
        ``error``: the file can not be read, is not a regular file, or is too large.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise error(f"{p}: can not read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{p}: not a regular file (a {what} must be one; FIFOs and devices are refused)")
    if max_bytes is not None and st.st_size > max_bytes:
        raise error(f"{p}: {st.st_size} bytes, more than the {max_bytes} a {what} may have")
    return p


def read_json_object(path, what: str, error: type[SpiralposError] = SpiralposError) -> dict:
    """The top-level JSON object of ``path``, or ``error`` with one line naming the file.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file should be, for the message, e.g. ``"pattern.json"``.
    error : SpiralposError subclass
        Raised when the file can not be read, is not JSON, or holds no object.

    Returns
    -------
    dict
        The object.

    Raises
    ------
    SpiralposError
        ``error``: the file can not be read, is not a regular file, is too large, is not
        JSON, or holds no object.
    """
    p = check_regular_file(path, what, error, MAX_JSON_BYTES)
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_JSON_BYTES + 1)
        d = loads_bounded(raw.decode("utf-8"))
    except OSError as exc:
        raise error(f"{p}: can not read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise error(f"{p}: not a {what} ({str(exc)[:200]})") from None
    if not isinstance(d, dict):
        raise error(f"{p}: not a {what} (top level is not an object)")
    return d


def json_safe(obj):
    """A copy of ``obj`` that JSON can carry: NaN and infinities become None, numpy -> Python.

    Parameters
    ----------
    obj : object
        Nested dicts, lists, tuples, numbers, numpy arrays and scalars.

    Returns
    -------
    object
        The same structure of dicts (str keys), lists and Python scalars.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return json_safe(obj.tolist())
    return obj


def write_atomic(path, data: bytes, *, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` whole or not at all (temp file, fsync, os.replace).

    Parameters
    ----------
    path : str or PathLike
        The file; its folder is made when missing.
    data : bytes
        What to write.
    mode : int
        The file's permission bits.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        The file can not be written (no temporary file is left).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # the rename itself durable too
        dfd = os.open(p.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on folders
        pass
    return p


def write_json_atomic(path, obj, *, indent: int | None = 2) -> Path:
    """``obj`` as JSON (NaN refused: use :func:`json_safe` first) to ``path``, atomically.

    Parameters
    ----------
    path : str or PathLike
        The file.
    obj : object
        What to write, as ``json.dumps`` takes it.
    indent : int, optional
        The JSON's indentation, characters (None: one line).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        ``obj`` holds NaN or an infinity.
    OSError
        The file can not be written.
    """
    text = json.dumps(obj, indent=indent, allow_nan=False) + "\n"
    return write_atomic(path, text.encode("utf-8"))
