# PRS-Mocap: `make run` and `make test` set up everything they need on a fresh
# Debian machine (Python 3.11 venv with the render extra's bpy, every package at
# the version of constraints.txt, Debian's Blender for the `blender -b` route),
# then do their job. Both are idempotent and quick when nothing changed: the venv
# is rebuilt only when pyproject.toml or constraints.txt changes.

PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENE  ?= scenes/vandriel2009.toml
RUN    ?= runs/default

.PHONY: run test lint bench venv system-deps clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (bpy 5.0.1 has cp311 wheels only)"; exit 1; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[render,test]'
	@touch $(STAMP)

# Debian packages the tests use: blender (3.4 on Debian 12) with its numpy for
# the `blender -b` route, chromium to open the HTML report headless.
system-deps:
	@if ! command -v blender >/dev/null || ! /usr/bin/python3 -c 'import numpy' 2>/dev/null \
	    || ! command -v chromium >/dev/null; then \
	  echo "installing Debian's blender, python3-numpy and chromium"; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q blender python3-numpy chromium; \
	fi

run: venv
	$(VENV)/bin/prs-mocap run $(SCENE) --out $(RUN)

# two pytest-xdist workers (one per core of the 2-core CI machine; TEST_WORKERS=N for
# another machine): tests/conftest.py groups the tests that share a fixture onto one
# worker and hands out the longest groups first
TEST_WORKERS ?= 2

test: venv system-deps
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

# the style rules of pyproject.toml [tool.ruff] over the whole tree
lint: venv
	$(VENV)/bin/ruff check .

# Every benchmark of benchmarks/ with its defaults, each printing its figures (its
# docstring gives the command and options): the self-contained ones, then those that
# measure the finished run RUN (bench_camera_calibration makes it with `prs-mocap run
# $(SCENE)` when it is missing). BENCH="lens lframe" runs only those.
BENCH ?= lframe plan_information lens calibration plan_predictions precision \
         reconstruction aniposelib render render_parallel normalised_errors \
         "study warm" "study dask" "camera_calibration --run $(RUN) --scene $(SCENE)" \
         "blobs_run $(RUN)" "c3d_round_trip $(RUN) --out $(RUN)-c3d"

bench: venv system-deps
	@for b in $(BENCH); do set -- $$b; n=$$1; shift; \
	  echo "== benchmarks/bench_$$n.py $$*"; $(PY) benchmarks/bench_$$n.py "$$@" || exit 1; done

clean:
	rm -rf $(VENV) runs
