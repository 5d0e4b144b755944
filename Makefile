# Set-up and the entry points of the README. Two environments, one per job:
#   .venv-serve  serving only: the `serve` extra (onnxruntime, FastAPI, uvicorn), no torch.
#                `make demo` adds the SDK with its plot extra (matplotlib) to it.
#   .venv        everything: torch (CPU build), the train/world/serve/dev extras and the SDK;
#                `make test`, training, export and the benchmarks use it.
PY ?= python3
VENV ?= .venv
SERVE_VENV ?= .venv-serve
BIN := $(VENV)/bin
SERVE_BIN := $(SERVE_VENV)/bin
STAMP := $(VENV)/.installed
SERVE_STAMP := $(SERVE_VENV)/.installed
DEMO_STAMP := $(SERVE_VENV)/.demo-installed
HOST ?= 127.0.0.1
PORT ?= 8000
# pip's own output stays, minus progress bars; our packages build without warnings.
PIP_QUIET ?= -q
TORCH_INDEX ?=

.PHONY: install install-serve demo serve test lint format clean demo-bundle bench-dispatch \
	bench-perception

$(STAMP): pyproject.toml setup.py clients/python/pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install $(PIP_QUIET) --upgrade pip
	# torch first, pinned. Here it is the CPU build on local disk. PyPI's Linux torch is the
	# CUDA build: TORCH_INDEX=https://download.pytorch.org/whl/cpu takes the CPU build instead.
	$(BIN)/python -m pip install $(PIP_QUIET) torch==2.13.0 \
		$(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(BIN)/python -m pip install $(PIP_QUIET) -e '.[dev]' -e 'clients/python[plot]'
	touch $(STAMP)

$(SERVE_STAMP): pyproject.toml setup.py
	test -x $(SERVE_BIN)/python || $(PY) -m venv $(SERVE_VENV)
	$(SERVE_BIN)/python -m pip install $(PIP_QUIET) -e '.[serve]'
	touch $(SERVE_STAMP)

$(DEMO_STAMP): $(SERVE_STAMP) clients/python/pyproject.toml
	$(SERVE_BIN)/python -m pip install $(PIP_QUIET) -e 'clients/python[plot]'
	touch $(DEMO_STAMP)

install: $(STAMP)

install-serve: $(SERVE_STAMP)

serve: $(SERVE_STAMP)
	$(SERVE_BIN)/artemis serve --host $(HOST) --port $(PORT)

# The shipped bundle plans the shipped example scene (examples/scene); prints it, draws it.
demo: $(DEMO_STAMP)
	$(SERVE_BIN)/artemis demo --out demo_plan.png

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# Where this workplace's podman wrapper exists (no Docker engine), the container test needs its
# configuration (runc, cgroupfs, ulimits); .ci/run installs podman through it first. Elsewhere
# the container test uses docker or podman if one can run a container, and skips otherwise.
# The suite runs in two parts: all but the `exclusive` tests spread over the cores by
# pytest-xdist (a worker per core, each test file on one worker, so module fixtures are built
# once), then the `exclusive` ones (latency and start-up bounds) alone on the cores.
test: lint
	if [ -x ../shared/tools/container-engine ]; then eval "$$(../shared/tools/container-engine env)"; fi; \
	$(BIN)/python -m pytest -q -n auto --dist loadfile -m "not exclusive" && \
	$(BIN)/python -m pytest -q -m exclusive

clean:
	rm -rf $(VENV) $(SERVE_VENV) build *.egg-info

# Rebuild bundles/artemis-demo from scratch: data -> cache -> train -> export -> evaluate.
demo-bundle: $(STAMP)
	BIN=$(BIN) scripts/regenerate_demo_bundle.sh

# Training samples/s of the three MoE dispatch modes (writes bench/results/dispatch.json).
bench-dispatch: $(STAMP)
	$(BIN)/python bench/bench_dispatch.py

# What options.perception adds to /plan latency (writes bench/results/perception.json).
bench-perception: $(STAMP)
	$(BIN)/python bench/bench_perception.py
