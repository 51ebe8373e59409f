# memslam: two commands do all the set-up on a fresh Debian machine (as root).
# `system` installs what is missing (ngspice, python3-venv, cmake and a C compiler for the
# FMI tile FMU, g++ for Brian2's standalone device in benchmarks/bench_neuron.py);
# `make test` sets MEMSLAM_REQUIRE_ALL=1, so that a test that needs one of them fails
# instead of skipping.
#   make demo   system packages, virtual environment, install, the main job
#   make test   the same set-up, then the whole test suite
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.memslam-installed
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test test-quick system venv brian2-venv figures report bench evaluate ablation tolerance rtl-synth measurements clean

system:
	@missing=""; \
	command -v ngspice >/dev/null 2>&1 || missing="$$missing ngspice"; \
	{ ldconfig -p 2>/dev/null | grep -q 'libngspice\.so\.0' || ls /usr/lib/*/libngspice.so.0 >/dev/null 2>&1; } || missing="$$missing libngspice0"; \
	command -v iverilog >/dev/null 2>&1 && command -v vvp >/dev/null 2>&1 || missing="$$missing iverilog"; \
	command -v yosys >/dev/null 2>&1 || missing="$$missing yosys"; \
	command -v $(PYTHON) >/dev/null 2>&1 || missing="$$missing python3"; \
	$(PYTHON) -c 'import venv, ensurepip' >/dev/null 2>&1 || missing="$$missing python3-venv"; \
	command -v cmake >/dev/null 2>&1 || missing="$$missing cmake"; \
	{ command -v cc || command -v gcc || command -v clang; } >/dev/null 2>&1 || missing="$$missing gcc"; \
	[ -e /usr/include/stdio.h ] || missing="$$missing libc6-dev"; \
	command -v g++ >/dev/null 2>&1 || missing="$$missing g++"; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  $(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends $$missing; \
	fi

# the packages are installed by uv (pinned, itself installed by the venv's pip): the same
# pins as pip would take, in about 7 s instead of 45 s on this 2-core machine; bytecode
# compiled at install as pip does (a process that may not write it would compile every
# module it imports each time)
UV_VERSION := 0.13.15
$(STAMP): pyproject.toml | system
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check uv==$(UV_VERSION)
	$(VENV)/bin/uv pip install --quiet --compile-bytecode --python $(PY) -e '.[test]'
	touch $(STAMP)

venv: system $(STAMP)

# Brian2, the peer of benchmarks/bench_neuron.py, in its own environment (its numpy is not
# the project's); the script makes it too when it is missing or its pins changed
BRIAN2_VENV := benchmarks/.brian2-venv
$(BRIAN2_VENV)/.installed: benchmarks/brian2-requirements.txt | system
	$(PYTHON) -m venv $(BRIAN2_VENV)
	$(BRIAN2_VENV)/bin/python -m pip install --quiet -r benchmarks/brian2-requirements.txt
	cp benchmarks/brian2-requirements.txt $@

brian2-venv: $(BRIAN2_VENV)/.installed

# the main job on the built-in default: the device check, then Rat-SLAM on T1 and its power
demo: venv
	$(PY) -m slam.warmup
	$(VENV)/bin/hwsim validate --quick
	mkdir -p out
	$(VENV)/bin/slam run --trajectory T1 --seed 0 --out out/demo-T1 --force
	$(VENV)/bin/hwsim report --counters out/demo-T1/counters.json \
	  --profile memristive-paper --profile memristive-scaled --profile digital-loihi

# every test the README promises: a missing ngspice, libngspice or evo fails by name.
# The numba kernels are compiled first, once, both groups side by side (slam.warmup); then
# one pytest worker per core (pytest-xdist), whole files per worker so that a module's
# fixtures (the flights several tests share) are built once, the longest files handed out
# first (tests/conftest.py: LONGEST_FIRST, hence --no-loadscope-reorder)
PYTEST_WORKERS ?= auto
PYTEST_DIST := -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder
test: venv
	$(PY) -m slam.warmup
	MEMSLAM_REQUIRE_ALL=1 $(PY) -m pytest -q $(PYTEST_DIST) --durations=15

# the slow SPICE tiles left out, and a missing tool skips (the summary names it)
test-quick: venv
	@echo "make test-quick: skips the slow SPICE tiles and any test whose tool is missing; make test runs everything"
	$(PY) -m slam.warmup
	MEMSLAM_REQUIRE_ALL=0 $(PY) -m pytest -q $(PYTEST_DIST) -m 'not slow'

figures: venv
	$(VENV)/bin/hwsim figures --out reports/figures --force

# reports/REPORT.md and reports/report/: the paper's figures and tables beside memslam's, energy
# and speed (benchmarks/make_report.py). RUNS repeated runs of T3 and T4 (100: the full report,
# about 2 hours on 2 cores); the runs are kept in build/report/ and a killed report resumes
RUNS ?= 100
report: venv
	$(PY) benchmarks/make_report.py --runs $(RUNS)

bench: venv
	$(PY) benchmarks/bench_neuron.py   # and Brian2 (benchmarks/.brian2-venv): 20 min with other jobs on the cores
	$(PY) benchmarks/bench_spice.py
	$(PY) benchmarks/bench_crossbar.py
	$(PY) benchmarks/bench_energy.py
	$(PY) benchmarks/bench_render.py
	$(PY) benchmarks/bench_slam.py
	$(PY) benchmarks/bench_rtl.py
	$(PY) benchmarks/bench_fmu.py
	$(PY) benchmarks/bench_stats.py    # 1 and 2 Dask workers, 4 runs each: about 4 min
	$(PY) benchmarks/bench_tile_spice.py   # 8x8, 16x16 and 32x32 over 100 ms: about 6 min

# Yosys: each module of rtl_models/ to generic cells, no latch allowed; counts to reports/
rtl-synth: venv
	$(VENV)/bin/hwsim rtl synth --out reports/rtl_cells.json --force

evaluate: venv
	$(PY) benchmarks/evaluate_slam.py --out reports/slam

# what each part of the Rat-SLAM buys per evaluation flight (after make evaluate): about 1 h on one core
ablation: venv
	$(PY) benchmarks/ablate_slam.py --evaluation reports/slam --out reports/slam/ablation

# where the pose cells break: every non-ideality swept on closure-dependent flights (hours on 2 cores),
# then the report's ablation and tolerance sections from the committed results
tolerance: venv
	$(PY) benchmarks/tolerance_sweeps.py --out reports/tolerance
	$(PY) benchmarks/make_report.py --update-sections

# docs/measurements.md from benchmarks/results/*.json
measurements: venv
	$(PY) benchmarks/make_measurements.py

clean:
	rm -rf $(VENV) $(BRIAN2_VENV) build *.egg-info .pytest_cache
