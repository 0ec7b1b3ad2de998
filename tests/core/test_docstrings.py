"""Every public function has a numpydoc docstring that names its parameters and its result.

Public: a name in a module's ``__all__`` that is defined in that module, anywhere under
``spiralpos`` except the command line (``spiralpos.cli``).  A function needs a docstring, a
``Parameters`` section naming every parameter (``self`` and ``cls`` aside) when it has any,
and a ``Returns`` (or ``Yields``) section unless it returns nothing: its return annotation is
None, or, without one, its body has no ``return <value>`` and no ``yield``.  A class needs a
docstring.  `make apidocs` builds the reference from these docstrings.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import pkgutil
import re
import textwrap

import spiralpos

_HEADER = re.compile(r"^(\w[\w ]*)\n-{3,}$", re.MULTILINE)
_NOTHING = {"None", "NoReturn", "Never", "typing.NoReturn", "typing.Never"}


def _sections(doc: str) -> dict[str, str]:
    """The numpydoc sections of a cleaned docstring, by title."""
    heads = list(_HEADER.finditer(doc))
    out = {}
    for i, h in enumerate(heads):
        end = heads[i + 1].start() if i + 1 < len(heads) else len(doc)
        out[h.group(1).strip()] = doc[h.end() : end]
    return out


def _documented_names(section: str) -> set[str]:
    """Names of the entries of a Parameters section: its unindented lines, ``a, b : float``."""
    names = set()
    for line in section.splitlines():
        if not line.strip() or line[0].isspace():
            continue
        head = line.split(" : ", 1)[0] if " : " in line else line.rstrip(":")
        for n in head.split(","):
            n = n.strip().lstrip("*")
            if n:
                names.add(n)
    return names


def _returns_value(func) -> bool:
    """Whether the body of ``func`` has a ``return <value>`` or a ``yield`` (nested defs aside)."""
    try:
        src = textwrap.dedent(inspect.getsource(inspect.unwrap(func)))
    except (OSError, TypeError):
        return True
    tree = ast.parse(src)
    fdef = next(n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)))
    todo = list(fdef.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(node, ast.Return) and node.value is not None:
            return True
        if isinstance(node, (ast.Yield, ast.YieldFrom)):
            return True
        todo.extend(ast.iter_child_nodes(node))
    return False


def docstring_problems(obj) -> list[str]:
    """What the docstring of a public function or class lacks (empty: nothing)."""
    # its own docstring, not a base class's, nor the signature a dataclass or NamedTuple is given
    own = obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__
    doc = inspect.cleandoc(own or "")
    if not doc.strip() or (inspect.isclass(obj) and doc.startswith(obj.__name__ + "(")):
        return ["no docstring"]
    if inspect.isclass(obj):
        return []
    out = []
    sections = _sections(doc)
    sig = inspect.signature(obj)
    params = [p for p in sig.parameters if p not in ("self", "cls")]
    if params:
        if "Parameters" not in sections:
            out.append("no Parameters section")
        else:
            named = _documented_names(sections["Parameters"] + "\n" + sections.get("Other Parameters", ""))
            missing = [p for p in params if p not in named]
            if missing:
                out.append(f"Parameters does not name {', '.join(missing)}")
    ret = sig.return_annotation
    if ret is inspect.Signature.empty:
        needs_returns = _returns_value(obj)
    else:
        needs_returns = ret is not None and str(ret).strip("'\"") not in _NOTHING
    if needs_returns and "Returns" not in sections and "Yields" not in sections:
        out.append("no Returns section")
    return out


def public_objects():
    """(module, name, object) of each public function and class of the package, cli aside."""
    for m in pkgutil.walk_packages(spiralpos.__path__, "spiralpos."):
        if m.name == "spiralpos.cli" or m.name.startswith("spiralpos.cli."):
            continue
        mod = importlib.import_module(m.name)
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name, None)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__ == m.name:
                yield m.name, name, obj


def test_public_functions_have_numpydoc_docstrings():
    bad = []
    count = 0
    for module, name, obj in public_objects():
        count += 1
        bad.extend(f"{module}.{name}: {p}" for p in docstring_problems(obj))
    assert count > 100, count
    assert not bad, f"{len(bad)} docstring problems:\n" + "\n".join(bad)


def _undocumented(a, b, *args, **kwargs):
    return a


def _half_documented(x_mm: float, y_mm: float, *, scale: float = 1.0) -> float:
    """Distance from the origin, mm.

    Parameters
    ----------
    x_mm : float
        Abscissa, mm.
    """
    return scale * (x_mm**2 + y_mm**2) ** 0.5


def _well_documented(x_mm, y_mm, *args, scale=1.0, **kwargs):
    """Distance from the origin, mm.

    Parameters
    ----------
    x_mm, y_mm : float
        The point, mm.
    *args : object
        Ignored.
    scale : float, optional
        Factor, relative.
    kwargs : dict
        Ignored.

    Returns
    -------
    float
        The distance, mm.
    """
    return scale * (x_mm**2 + y_mm**2) ** 0.5


def _no_result(path: str) -> None:
    """Nothing to return.

    Parameters
    ----------
    path : str
        A path.
    """


def _implicit_no_result(path):
    """Nothing to return, no annotation.

    Parameters
    ----------
    path : str
        A path.
    """

    def inner():
        return 1

    inner()


class _Undocumented:
    pass


@dataclasses.dataclass
class _UndocumentedData:
    x_mm: float


class _InheritsDoc(_UndocumentedData):
    pass


def test_checker_catches_bad_docstrings():
    assert docstring_problems(_undocumented) == ["no docstring"]
    assert docstring_problems(_Undocumented) == ["no docstring"]
    assert docstring_problems(_UndocumentedData) == ["no docstring"]
    assert docstring_problems(_InheritsDoc) == ["no docstring"]
    assert docstring_problems(_InheritsDoc.__mro__[-1]) == []  # object: documented
    assert docstring_problems(_half_documented) == ["Parameters does not name y_mm, scale", "no Returns section"]
    assert docstring_problems(_well_documented) == []
    assert docstring_problems(_no_result) == []
    assert docstring_problems(_implicit_no_result) == []
    assert docstring_problems(lambda: 1) == ["no docstring"]
