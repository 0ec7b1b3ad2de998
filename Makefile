# Two targets for a fresh machine: `make demo` (set up, then the demo on the simulated rig)
# and `make test` (set up, then the whole test-suite).  Set-up is a virtualenv in .venv.
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS ?= dev,plots,hardware,web,peers

.PHONY: demo test setup bench clean

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $@

setup: $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/spiralpos demo --out demo-output

test: $(VENV)/.installed
	$(PY) -m pytest

bench: $(VENV)/.installed
	for b in benchmarks/*.py; do case $$b in */_*) ;; *) $(PY) $$b || exit 1;; esac; done

clean:
	rm -rf $(VENV) demo-output
