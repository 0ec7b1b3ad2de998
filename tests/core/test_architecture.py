"""Arrows point one way: the core never imports devices, control, web, cli, peers or hardware."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "spiralpos"
CORE = ["errors.py", "geometry.py", "pose.py", "pattern.py", "raster.py", "presets.py",
        "pattern_report.py", "paper", "twin", "locator"]
OUTER = ("devices", "control", "web", "cli", "peers")
HARDWARE_AND_WEB = ("serial", "nidaqmx", "harvesters", "fastapi", "starlette", "uvicorn", "playwright")


def _modules(entry: str):
    p = SRC / entry
    return [p] if p.is_file() else sorted(p.rglob("*.py"))


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg_parts = path.relative_to(SRC.parent).with_suffix("").parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg_parts[: len(pkg_parts) - node.level + 1]
                mod = ".".join(base + ((node.module,) if node.module else ()))
                yield mod
                if node.module is None:
                    for a in node.names:
                        yield f"{mod}.{a.name}"
            else:
                yield node.module or ""


@pytest.mark.parametrize("entry", CORE)
def test_core_does_not_import_outer_layers(entry):
    bad = []
    for path in _modules(entry):
        for name in _imports(path):
            top = name.split(".")
            if top[0] == "spiralpos" and len(top) > 1 and top[1] in OUTER:
                bad.append(f"{path.relative_to(SRC)} imports {name}")
            if top[0] in HARDWARE_AND_WEB:
                bad.append(f"{path.relative_to(SRC)} imports {name}")
    assert not bad, "\n".join(bad)


def test_importing_spiralpos_loads_no_hardware_or_web_library():
    code = ("import sys, spiralpos, spiralpos.twin, spiralpos.locator, spiralpos.devices, spiralpos.control; "
            f"print(sorted(m for m in {HARDWARE_AND_WEB!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
