# STSR: set up, run, test. Needs python3.11 (with venv), gcc, g++ and cmake; nothing else, no ROS install, no sourcing.
#
#   make run    create .venv if needed, install everything, run the trainer on its default scenario
#   make test   create .venv if needed, install everything, run ruff (lint and format check), mypy and the pytest tiers
#   make test-fast  the unit tier without its slow tests, in parallel: the edit loop
#
# Each install step leaves a stamp in .venv and is redone only when its inputs change.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip

# torch goes in first and by exact version: left to the resolver, a loose torch requirement pulls a CUDA build of
# several GB. Where the CPU wheel is not on the pip index already, give the index, e.g.
#   make install TORCH_PIP_ARGS='--index-url https://download.pytorch.org/whl/cpu'
TORCH := torch==2.13.0
TORCH_PIP_ARGS ?=
PIP_VERSION := pip==26.3
# Everything: the simulator, the trainer, the robot side, Ray and the dev tools. A robot needs only `pip install '.[ros]'`
# (plus the stsr_msgs wheel): numpy and ROS, no torch, numba or pettingzoo.
EXTRAS := sim,train,ros,ray,dev

PROJECT_INPUTS := pyproject.toml $(shell find ros_resources -type f 2>/dev/null) stsr_ros/launch/team.launch.py
MSGS_INPUTS := $(wildcard msg_schemas/msg/*.msg) msg_schemas/CMakeLists.txt msg_schemas/package.xml msg_schemas/pyproject.toml

# Every test and local run of ROS nodes keeps DDS discovery on loopback. pytest collects the tiers under tests/
# (unit, ros, smoke, fuzz; tests/helpers holds shared helpers), which the markers `ros`, `smoke` and `fuzz` select.
TEST_ENV := ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# Parallel test workers (pytest-xdist), one per core of a 2-core machine. A test file stays on one worker (loadfile):
# its module fixtures are built once, and a ROS test takes its own DDS domain (tests/conftest.py locks it across
# processes), so workers never share one. PYTEST_WORKERS=0 runs in this process. Three workers were tried on
# 2026-12-21 (the ROS tier waits on discovery: 7 ROS files on 2 workers used 0.70 of a core where CPU-bound ones
# would take 1.0, under load): idle fresh clones then took pytest 10 min 9 s and 10 min 24 s for 739 tests, against
# 9 min 43 s for 670 tests on 2 workers the session before, the same time per test; not kept.
PYTEST_WORKERS ?= 2
PYTEST_PARALLEL := -n $(PYTEST_WORKERS) --dist loadfile

.PHONY: help install run test test-fast lint typecheck pytest clean

help:
	@echo "make run     set up .venv (first time) and run python -m stsr_train"
	@echo "make test    set up .venv (first time) and run ruff, mypy and pytest (unit, ros, smoke, fuzz, install)"
	@echo "make test-fast  the unit tier without the tests marked slow (the edit loop)"
	@echo "make install set up or update .venv only"
	@echo "make clean   remove .venv"

$(VENV)/.stamp-venv:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q $(PIP_VERSION)
	@# The venv's share/ holds package.xml files of every ROS wheel: keep `colcon build` in the checkout out of it.
	touch $(VENV)/COLCON_IGNORE
	touch $@

$(VENV)/.stamp-torch: $(VENV)/.stamp-venv
	$(PIP) install $(TORCH_PIP_ARGS) $(TORCH)
	touch $@

# Editable, so the checkout is what runs; hatchling's shared-data also puts the ROS index markers, package.xml
# files, lib/<pkg>/<exe> shims and share/stsr_ros/launch/ under .venv (re-run when they change: shared-data is copied).
$(VENV)/.stamp-project: $(VENV)/.stamp-torch $(PROJECT_INPUTS)
	$(PIP) install -e '.[$(EXTRAS)]'
	touch $@

# The ROS interface package stsr_msgs. Its build requirements (pinned in msg_schemas/pyproject.toml) go into the
# venv first and the build runs without isolation: faster than pip re-creating a build environment each time.
# Order-only on the project: a pyproject.toml edit does not rebuild the messages.
$(VENV)/.stamp-msgs: $(MSGS_INPUTS) | $(VENV)/.stamp-project
	$(PY) -c 'import subprocess, sys, tomllib; \
	reqs = tomllib.load(open("msg_schemas/pyproject.toml", "rb"))["build-system"]["requires"]; \
	subprocess.run([sys.executable, "-m", "pip", "install", "-q", *reqs], check=True)'
	$(PIP) install --no-build-isolation --no-deps --force-reinstall ./msg_schemas
	$(PY) -c 'import stsr_msgs.msg'
	touch $@

install: $(VENV)/.stamp-msgs

run: install
	$(PY) -m stsr_train

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: install
	$(VENV)/bin/mypy sim_node stsr_train stsr_ros lab bench

# The 25 slowest tests end the report: where the suite's time goes, for whoever makes it faster.
pytest: install
	$(TEST_ENV) $(PY) -m pytest $(PYTEST_PARALLEL) --durations=25 tests

test-fast: install
	$(TEST_ENV) $(PY) -m pytest -n 2 --dist loadfile -m "not slow" tests/unit

# mypy (one process, ~1 min cold) runs beside pytest's workers: it fills their start-up and waiting gaps instead of
# adding its minute to the wall clock. Either failing fails `make test`.
test: lint
	$(MAKE) --no-print-directory -j2 typecheck pytest

clean:
	rm -rf $(VENV)
