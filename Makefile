# Set-up and the two entry points of the README. Everything installs into .venv.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: install demo serve test lint format clean demo-bundle bench-dispatch

$(STAMP): pyproject.toml setup.py clients/python/pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned: the CPU build on local disk (an unpinned torch pulls a CUDA build)
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]' -e clients/python
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/artemis demo --config demo

serve: $(STAMP)
	$(BIN)/artemis serve --host $(HOST) --port $(PORT)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# Where this workplace's podman wrapper exists (no Docker engine), the container test needs its
# configuration (runc, cgroupfs, ulimits); .ci/run installs podman through it first.
test: lint
	if [ -x ../shared/tools/container-engine ]; then eval "$$(../shared/tools/container-engine env)"; fi; \
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info

# Rebuild bundles/artemis-demo from scratch: data -> cache -> train -> export -> evaluate.
demo-bundle: $(STAMP)
	BIN=$(BIN) scripts/regenerate_demo_bundle.sh

# Training samples/s of the three MoE dispatch modes (writes bench/results/dispatch.json).
bench-dispatch: $(STAMP)
	$(BIN)/python bench/bench_dispatch.py
