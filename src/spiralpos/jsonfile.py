"""Reading the project's JSON files (pattern.json, frame.json, camera.json, ...) in one way."""

from __future__ import annotations

import json
import math
from pathlib import Path

from .errors import SpiralposError

__all__ = ["read_json_object", "json_safe"]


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
    """
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except OSError as exc:
        raise error(f"{p}: can not read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{p}: not a {what} ({exc})") from None
    if not isinstance(d, dict):
        raise error(f"{p}: not a {what} (top level is not an object)")
    return d


def json_safe(obj):
    """A copy of ``obj`` that JSON can carry: NaN and infinities become None, numpy -> Python."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return json_safe(obj.tolist())
    return obj
