"""Small helpers shared by the sub-commands."""

from __future__ import annotations

import json
import math
import sys


def print_json(obj) -> None:
    """One JSON object on one line; NaN and infinities become null (JSON has none)."""
    print(json.dumps(_clean(obj), separators=(",", ":")))
    sys.stdout.flush()


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return _clean(obj.item())
    return obj
