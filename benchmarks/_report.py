"""Write one benchmark's section of docs/performance.md, leaving the others alone.

Each benchmark owns the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->``;
the section starts with the machine and the date so that figures are never read without
them.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "performance.md"
HEADER = """# Performance

Every figure here is written by a script in `benchmarks/` (run them all with `make bench`).
Speed targets are ratios measured in the same process, because absolute times on shared
machines are noisy; each section names the machine and the date it was measured on.
"""


def machine_line() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"Measured {_dt.date.today().isoformat()} on {cpu}, {os.cpu_count()} logical cores, "
        f"Python {platform.python_version()}, {platform.system()} {platform.release()}."
    )


def write_section(name: str, markdown: str) -> Path:
    """Replace (or append) the section ``name`` of docs/performance.md."""
    DOC.parent.mkdir(parents=True, exist_ok=True)
    text = DOC.read_text() if DOC.exists() else HEADER
    body = f"<!-- BEGIN {name} -->\n{markdown.rstrip()}\n\n_{machine_line()}_\n<!-- END {name} -->"
    pat = re.compile(rf"<!-- BEGIN {re.escape(name)} -->.*?<!-- END {re.escape(name)} -->", re.S)
    text = pat.sub(lambda _m: body, text) if pat.search(text) else text.rstrip() + "\n\n" + body + "\n"
    DOC.write_text(text)
    return DOC


def blur_ms(frame, batches: int = 3, per_batch: int = 5) -> float:
    """The speed reference: median over batches of the mean CPU time (single thread, as the
    calls it is compared with) of one cv2.GaussianBlur 5x5 of ``frame``, ms."""
    import time

    import cv2
    import numpy as np

    out = []
    for _ in range(batches):
        t = time.process_time()
        for _ in range(per_batch):
            cv2.GaussianBlur(frame, (5, 5), 0)
        out.append(1e3 * (time.process_time() - t) / per_batch)
    return float(np.median(out))
