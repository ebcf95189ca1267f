# Two commands do everything on a fresh machine:
#   make test   create .venv if needed, install pinned deps + the package, run every test
#   make demo   create .venv if needed, install, run the demo
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.deps-installed
export OMP_NUM_THREADS ?= 1

.PHONY: install test demo bench clean

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

# The package itself is re-installed every time (cheap, --no-deps) so that the
# console scripts and data files always match the working tree.
install: $(STAMP)
	$(PY) -m pip install --quiet --no-deps --force-reinstall --no-build-isolation .

test: install
	$(PY) -m pytest -q -p no:cacheprovider test

demo: install
	$(VENV)/bin/origami-paper stiffness-demo --out out/stiffness_demo

bench: install
	$(VENV)/bin/origami-bench --out out/bench_model.json

clean:
	rm -rf build install log *.egg-info out
