# One entry point for set-up, the main job, tests and benchmarks.
# Every target is idempotent: on a set-up machine `make setup` installs nothing.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_PACKAGES := stockfish libegl1 libgl1-mesa-dri libosmesa6 xz-utils chromium g++
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export TF_CPP_MIN_LOG_LEVEL ?= 2

.PHONY: setup system-deps run test lint format bench clean-venv

setup: system-deps $(STAMP)

# Debian packages: Stockfish (lands in /usr/games), EGL/Mesa for headless MuJoCo,
# g++ for the search's C++ kernel (actors/mcts/cpu/csrc, built on first use),
# and python3-venv when the interpreter cannot make a venv on its own.
system-deps:
	@missing=""; \
	for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	$(PYTHON) -c "import ensurepip, venv" >/dev/null 2>&1 || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
	  echo "apt-get install:$$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

$(STAMP): requirements.lock pyproject.toml
	@$(PYTHON) -c 'import sys; v = sys.version_info[:2]; sys.exit(0 if v == (3, 11) else f"Python 3.11 is required, {sys.executable} is {v[0]}.{v[1]}")'
	@[ -x $(VPY) ] || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q --disable-pip-version-check -r requirements.lock
	$(VPY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(VPY) -m pip check
	$(VPY) -c "from actors.mcts.cpu.top_k_logsumexp import native_status; print('top_k_logsumexp kernel:', native_status())"
	@touch $@

# The main job: the whole pipeline at small scale on the embedded default
# (fixture games -> dataset -> codes -> training via Reverb -> report -> suite).
run: setup
	$(VPY) -m pipeline.main_job --out runs/main

# Test files run on TEST_WORKERS pytest-xdist workers (by file, so a file's
# module fixtures are built once); TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= 2
test: setup
	$(VPY) -m pytest -q $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile) --durations=10

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# The headline figure of each benchmark area (bench/, numbers in BENCHMARKS.md), a few
# minutes in all; `python -m bench.AREA --help` lists each area's other measurements.
bench: setup
	$(VPY) -m bench

clean-venv:
	rm -rf $(VENV)
