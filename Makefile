# Two targets for a fresh machine: `make demo` (set up, then the demo on the simulated rig)
# and `make test` (set up, then the whole test-suite).  Set-up is a virtualenv in .venv.
# `make lint` (ruff and mypy) and `make apidocs` (the API reference, into build/api) are
# what CI runs before the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS ?= dev,plots,hardware,web,peers,docs
LINT_PATHS := src tests benchmarks
# FORMAT_CHECK=1 (the default) adds `ruff format --check` to `make lint`; 0 leaves it out.
FORMAT_CHECK ?= 1

.PHONY: demo test setup bench lint lint-ruff lint-mypy apidocs clean

# Re-made when the dependencies or the EXTRAS change.
$(VENV)/.installed: pyproject.toml Makefile
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $@

setup: $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/spiralpos demo --out demo-output

test: $(VENV)/.installed
	$(PY) -m pytest

# Two parts, so that `make -k lint` reports both.
lint: lint-ruff lint-mypy

lint-ruff: $(VENV)/.installed
	$(VENV)/bin/ruff check --output-format concise $(LINT_PATHS)
ifeq ($(FORMAT_CHECK),1)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)
endif

lint-mypy: $(VENV)/.installed
	$(VENV)/bin/mypy

# The API reference from the docstrings (numpydoc); a docstring Sphinx or numpydoc can not
# read fails the build (-W), every such problem is listed (--keep-going).
apidocs: $(VENV)/.installed
	rm -rf build/api docs/api/generated
	$(VENV)/bin/sphinx-build -q -W --keep-going -b html docs/api build/api

bench: $(VENV)/.installed
	for b in benchmarks/*.py; do case $$b in */_*) ;; *) $(PY) $$b || exit 1;; esac; done

clean:
	rm -rf $(VENV) demo-output build
