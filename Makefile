# Two commands do everything on a fresh machine:
#   make test   create .venv if needed, install pinned deps + the package, run every test
#   make demo   create .venv if needed, install, run the demo
# and, for development, `make test-fast` (the unit tests, under a minute), `make test-ros`,
# `make test-science` (the three kinds of test/; `make test` runs them all).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.deps-installed
PKG_STAMP := $(VENV)/.pkg-installed
export OMP_NUM_THREADS ?= 1

.PHONY: install test test-fast test-ros test-science lint demo paper bench clean

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

# The package is installed editable (`pip install -e .`, as `colcon build --symlink-install`
# does): the venv's console scripts and every `import origami_ros` run the source tree itself,
# so a code change needs no re-install and the model's numba kernels are compiled once, into
# the source tree's cache. Only a change of setup.py / setup.cfg / package.xml (new console
# scripts, data files) re-installs. Then the kernels are compiled (or loaded from the cache)
# with progress, so that no node or demo sits silent for minutes compiling on first use.
$(PKG_STAMP): $(STAMP) setup.py setup.cfg package.xml
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

install: $(PKG_STAMP)
	cd / && NUMBA_NUM_THREADS=1 $(abspath $(PY)) -m origami_ros.model.warmup

test: install
	$(PY) -m pytest -q -p no:cacheprovider test

test-fast: install
	$(PY) -m pytest -q -p no:cacheprovider test/unit

# The linter alone (ruff.toml; test/unit/test_lint.py runs the same check in `make test`).
lint: $(STAMP)
	$(PY) -m ruff check --config ruff.toml origami_ros test benchmarks tools launch setup.py

test-ros: install
	$(PY) -m pytest -q -p no:cacheprovider test/ros

test-science: install
	$(PY) -m pytest -q -p no:cacheprovider test/science

# The ROS 2 bringup with the shipped one_obstacle co-optimised checkpoint: sets the design's
# stiffness through the scheduler, waits for /stiffness_ready, runs one policy episode on the
# simulated arm, records it to MCAP and prints the result (exit status 1 if the episode failed).
# A per-run DDS domain keeps it away from other ROS 2 graphs on this machine.
demo: install
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$$$ % 200 + 20 ))} \
	  $(VENV)/bin/origami-bringup --out out/demo

# The paper's figures: stiffness demonstrations and the co-optimisation results table.
paper: install
	$(VENV)/bin/origami-paper stiffness-demo --out out/stiffness_demo
	$(VENV)/bin/origami-paper coopt --checkpoints checkpoints --out out/coopt
	$(VENV)/bin/origami-paper reachability --checkpoints checkpoints --out out/coopt

bench: install
	$(PY) benchmarks/bench_model.py --out out/bench_model.json
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$$$ % 200 + 20 ))} \
	  $(PY) benchmarks/bench_ros.py --out out/bench_ros.json

clean:
	rm -rf build install log *.egg-info out
