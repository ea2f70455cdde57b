# rvdslam: the two set-up commands of the README, plus benchmarks. Every target installs what it
# needs by itself, idempotently: the system library Open3D needs, a virtual environment, the package.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
GRAPH  ?= graphs/default.yaml
export RERUN_ANALYTICS := 0

.PHONY: run test lint typecheck bench setup clean

run: $(STAMP)                 ## run the main job: the default graph
	$(VENV)/bin/rvdslam run $(GRAPH) $(ARGS)

test: $(STAMP) typecheck      ## lint, type check, then the whole test suite
	$(VENV)/bin/ruff check runtime nodes tests bench
	$(VENV)/bin/ruff format --check runtime nodes tests bench
	$(VENV)/bin/pytest $(PYTEST_ARGS)

typecheck: $(STAMP)           ## mypy on the runtime and the domain library (pyproject.toml)
	@mkdir -p build/typecheck && ln -sfn ../.. build/typecheck/rvdslam
	$(VENV)/bin/mypy

bench: $(STAMP)               ## every benchmark, one line per figure
	@bash -c 'source .ci/system-deps.sh && need_apt libmrpt-vision-dev "MRPT, the DIFODO reference"'
	$(PY) -m bench $(ARGS)

setup: $(STAMP)

$(STAMP): pyproject.toml
	@bash -c 'source .ci/system-deps.sh && need_lib libusb-1.0.so.0 libusb-1.0-0 "Open3D"'
	@bash -c 'source .ci/system-deps.sh && need_apt graphviz "rvdslam graph (optional: without it a matplotlib layout)"' || true
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "rvdslam needs Python 3.11 or newer")'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@# open3d-cpu replaced open3d (same files): drop an old CUDA build so they do not mix
	$(PY) -m pip show --quiet open3d 2>/dev/null && $(PY) -m pip uninstall --quiet -y open3d open3d-cpu || true
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache bench/build
