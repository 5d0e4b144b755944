# Set-up and the entry points of the README. Two environments, one per job, each installed
# from its lock file (requirements/*.lock, refreshed by `make lock`), then the project's own
# packages on top without dependencies, then `pip check`:
#   .venv-serve  serving only: the `serve` extra (onnxruntime, FastAPI, uvicorn) and the bare SDK,
#                no torch (requirements/serve.lock). `make demo` adds the SDK's plot extra.
#   .venv        everything: torch (CPU build), the train/world/serve/dev extras and the SDK
#                (requirements/dev.lock); `make test`, training, export and the benchmarks use it.
PY ?= python3
VENV ?= .venv
SERVE_VENV ?= .venv-serve
BIN := $(VENV)/bin
SERVE_BIN := $(SERVE_VENV)/bin
STAMP := $(VENV)/.installed
SERVE_STAMP := $(SERVE_VENV)/.installed
DEMO_STAMP := $(SERVE_VENV)/.demo-installed
DEV_LOCK := requirements/dev.lock
SERVE_LOCK := requirements/serve.lock
HOST ?= 127.0.0.1
PORT ?= 8000
# pip's own output stays, minus progress bars; our packages build without warnings.
PIP_QUIET ?= -q
# The lock pins torch's CPU build (2.13.0+cpu). Here it lies on local disk; elsewhere
# TORCH_INDEX=https://download.pytorch.org/whl/cpu is where pip finds it.
TORCH_INDEX ?=

.PHONY: install install-serve demo serve test lint format clean lock demo-bundle bench-dispatch \
	bench-perception

$(STAMP): $(DEV_LOCK) pyproject.toml setup.py clients/python/pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install $(PIP_QUIET) --upgrade pip
	$(BIN)/python -m pip install $(PIP_QUIET) -r $(DEV_LOCK) \
		$(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX))
	$(BIN)/python -m pip install $(PIP_QUIET) --no-deps -e . -e clients/python
	$(BIN)/python -m pip check
	touch $(STAMP)

$(SERVE_STAMP): $(SERVE_LOCK) pyproject.toml setup.py clients/python/pyproject.toml
	test -x $(SERVE_BIN)/python || $(PY) -m venv $(SERVE_VENV)
	$(SERVE_BIN)/python -m pip install $(PIP_QUIET) -r $(SERVE_LOCK)
	$(SERVE_BIN)/python -m pip install $(PIP_QUIET) --no-deps -e . -e clients/python
	$(SERVE_BIN)/python -m pip check
	touch $(SERVE_STAMP)

# The SDK's plot extra (matplotlib) at the versions of the full lock.
$(DEMO_STAMP): $(SERVE_STAMP) $(DEV_LOCK)
	$(SERVE_BIN)/python -m pip install $(PIP_QUIET) -c $(DEV_LOCK) -e 'clients/python[plot]'
	$(SERVE_BIN)/python -m pip check
	touch $(DEMO_STAMP)

# Re-resolve pyproject.toml's ranges into requirements/*.lock (fresh venvs, newest releases);
# run it after changing a range or to move to newer releases, then `make test`.
lock:
	PY=$(PY) TORCH_INDEX=$(TORCH_INDEX) scripts/lock.sh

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
