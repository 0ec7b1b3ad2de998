"""Arrows point one way: the core never imports devices, control, web, cli, peers or hardware."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "spiralpos"
CORE = [
    "errors.py",
    "geometry.py",
    "pose.py",
    "pattern.py",
    "raster.py",
    "presets.py",
    "pattern_report.py",
    "paper",
    "twin",
    "locator",
]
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
    code = (
        "import sys, spiralpos, spiralpos.twin, spiralpos.locator, spiralpos.devices, spiralpos.control; "
        f"print(sorted(m for m in {HARDWARE_AND_WEB!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


# --- the locator's layers -------------------------------------------------------------
# A module of the locator may import only modules of its own layer or of a lower one
# (its own layer only without a circle, checked below).  Lower numbers are lower.
LOCATOR_LAYERS = {
    "kernels": 0,
    "limits": 1,
    "fix": 1,
    "view": 1,
    "models": 1,
    "frontend": 2,
    "lattice": 3,
    "spiral_fit": 4,
    "fusion": 4,
    "uncertainty": 5,
    "integrity": 5,
    "polish": 6,
    "paper_coarse": 7,
    "locate": 8,
}
PACKAGE = "spiralpos"


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _all_modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _import_nodes(path: Path):
    """(node, absolute module, imported names, at function level) of every spiralpos import."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    pkg = _module_name(path).split(".") if is_pkg else _module_name(path).split(".")[:-1]
    top_level = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == PACKAGE:
                    yield node, a.name, [], id(node) not in top_level
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] == PACKAGE:
                yield node, mod, [a.name for a in node.names], id(node) not in top_level


def _targets(mod: str, names, modules) -> list[str]:
    """The modules an import loads: a package's __init__ and, for ``from pkg import sub``,
    the submodule."""
    out = [mod] if mod in modules else []
    for n in names:
        if f"{mod}.{n}" in modules:
            out.append(f"{mod}.{n}")
    return out


def _graph(include_function_level: bool = True) -> dict[str, set[str]]:
    modules = _all_modules()
    g: dict[str, set[str]] = {m: set() for m in modules}
    for m, path in modules.items():
        for _node, mod, names, lazy in _import_nodes(path):
            if lazy and not include_function_level:
                continue
            for t in _targets(mod, names, modules):
                if t != m:
                    g[m].add(t)
        # a package's submodule loads the package first (its __init__)
        parts = m.split(".")
        for i in range(1, len(parts)):
            parent = ".".join(parts[:i])
            if parent in modules and parent != m:
                g[m].add(parent)
    return g


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in g:
        if v not in index:
            visit(v)
    return out


def _graph_without_package_edges(g):
    """The graph without the edges from a submodule to its own package's __init__ (which
    only re-exports: an __init__ importing its submodules is no circle)."""
    return {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in g.items()}


def test_no_import_circle_even_with_function_level_imports():
    # function-level imports count: a lazy import may keep a heavy library off the import
    # path, it may not hide a circle
    cycles = _cycles(_graph_without_package_edges(_graph(include_function_level=True)))
    assert not cycles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_private_name_imported_across_modules():
    modules = _all_modules()
    bad = []
    for m, path in modules.items():
        for node, mod, names, _lazy in _import_nodes(path):
            for n in names:
                if n.startswith("_") and not n.startswith("__") and f"{mod}.{n}" not in modules:
                    bad.append(f"{m}:{node.lineno} imports {n} from {mod}")
    assert not bad, "\n".join(bad)


def _locator_layer(mod: str) -> int | None:
    parts = mod.split(".")
    if parts[:2] != [PACKAGE, "locator"]:
        return None
    if len(parts) == 2:
        return 99  # the package's __init__: the public API, above everything
    return LOCATOR_LAYERS[parts[2]]


def test_every_locator_module_has_a_layer():
    missing = [
        m for m in _all_modules() if m.startswith("spiralpos.locator.") and m.split(".")[2] not in LOCATOR_LAYERS
    ]
    assert not missing, f"add these to LOCATOR_LAYERS: {missing}"


def test_locator_imports_point_down_its_layers():
    modules = _all_modules()
    bad = []
    for m, path in modules.items():
        lm = _locator_layer(m)
        if lm is None:
            continue
        for node, mod, names, _lazy in _import_nodes(path):
            for t in _targets(mod, names, modules):
                lt = _locator_layer(t)
                if lt is not None and lt > lm and not t.startswith(m + "."):
                    bad.append(f"{m} (layer {lm}) imports {t} (layer {lt}) at line {node.lineno}")
    assert not bad, "\n".join(bad)


def test_locator_and_calibration_have_no_function_level_spiralpos_imports():
    bad = []
    for m, path in _all_modules().items():
        if not m.startswith(("spiralpos.locator", "spiralpos.calibration")):
            continue
        for node, mod, _names, lazy in _import_nodes(path):
            if lazy:
                bad.append(f"{m}:{node.lineno} imports {mod} inside a function")
    assert not bad, "\n".join(bad)


def test_runtime_never_imports_calibration_and_kernels_import_nothing_above():
    g = _graph()
    bad = []
    for m, ts in g.items():
        for t in ts:
            if m.startswith("spiralpos.locator") and t.startswith("spiralpos.calibration"):
                bad.append(f"runtime {m} imports {t}")
            if (
                m.startswith("spiralpos.locator.kernels")
                and not t.startswith("spiralpos.locator.kernels")
                and t not in ("spiralpos", "spiralpos.locator")
            ):
                bad.append(f"kernel {m} imports {t}")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_circle_and_an_upward_import():
    # the checks above can fail: a made-up graph with a circle, and a layer inversion
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _locator_layer("spiralpos.locator.locate") > _locator_layer("spiralpos.locator.frontend")
    assert _locator_layer("spiralpos.locator.kernels.spiral") == 0
