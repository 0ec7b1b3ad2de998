"""Small helpers shared by the sub-commands."""

from __future__ import annotations

import json
import sys

from ..jsonfile import json_safe


def print_json(obj) -> None:
    """One JSON object on one line; NaN and infinities become null (JSON has none)."""
    print(json.dumps(json_safe(obj), separators=(",", ":")))
    sys.stdout.flush()
