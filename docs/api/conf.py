"""Sphinx configuration of the API reference: `make apidocs` builds it into build/api.

The pages come from the docstrings (numpydoc format) of each package's ``__all__``.  The
build runs with ``-W --keep-going``: a docstring that numpydoc or docutils can not read
fails it.  Cross-references are not checked (``nitpicky`` off).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "src")))

from spiralpos import __version__

project = "spiralpos"
author = "spiralpos contributors"
copyright = "spiralpos contributors"
release = version = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
]

templates_path = ["_templates"]
exclude_patterns = ["_build"]
root_doc = "index"
nitpicky = False

# One page per public object; a module's members are its __all__.
autosummary_generate = True
autosummary_ignore_module_all = False
autosummary_imported_members = False
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"  # the numpydoc sections carry the types, with their units
# Optional hardware and peer libraries: not needed to read the docstrings.
autodoc_mock_imports = ["serial", "nidaqmx", "harvesters", "pupil_apriltags"]

# The top level re-exports names whose home is a documented subpackage (spiralpos.Fix is
# spiralpos.locator.Fix): their top-level pages are not indexed, so that one object is one
# target.
_HOMES = ("spiralpos.locator", "spiralpos.calibration", "spiralpos.twin", "spiralpos.devices",
          "spiralpos.control", "spiralpos.pattern")


def _reexported() -> list[str]:
    import spiralpos

    out = []
    for name in spiralpos.__all__:
        home = getattr(getattr(spiralpos, name), "__module__", "") or ""
        if home.startswith(_HOMES):
            out.append(f"spiralpos.{name}")
    return out


autosummary_context = {"not_indexed": _reexported()}

# Checks that find a docstring numpydoc reads wrongly (a section it does not know, sections
# out of order, a documented parameter the signature does not have, "x: int" for "x : int").
# The checks for what is missing (PR01, RT01, GL08, ...) can be added here as the
# docstrings are completed.
numpydoc_validation_checks = {"GL06", "GL07", "GL09", "GL10", "PR02", "PR10"}

numpydoc_show_class_members = False  # the class template lists the members
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = True

html_theme = "alabaster"
html_title = f"spiralpos {release} API reference"
html_static_path: list[str] = []
