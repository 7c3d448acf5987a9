# Two commands on a fresh machine:  `make all` (whole pipeline on the bundled data) and `make test`.
# Every target creates/updates the local virtual environment .venv on its own.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIPE   := $(VENV)/bin/pipeline
STAMP  := $(VENV)/.installed
OUT    := out

.PHONY: all test test-all lint format bench venv clean data ingest fit envelope simulate report thrown

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev,ray]'
	$(PIPE) warmup  # compile the simulation's numba kernels into their cache once (~30 s), not on the first simulate
	touch $(STAMP)

# ---------------------------------------------------------------- the pipeline on the bundled data
# `make all` ends with the regression gate on its own report (docs/report.md, "The regression
# gate"): exit 1, one line per regressed metric, when the campaign does worse than the baseline.
all: report thrown

ingest: $(STAMP)
	@mkdir -p $(OUT)
	$(PIPE) ingest data/demos_ros1.bag -o $(OUT)/demos_ros1.npz
	$(PIPE) ingest data/demos_ros2_mcap -o $(OUT)/demos_ros2_mcap.npz
	$(PIPE) ingest data/demos_ros2_sqlite3 -o $(OUT)/demos_ros2_sqlite3.npz
	$(PIPE) ingest data/demos_foxglove.mcap -o $(OUT)/demos_foxglove.npz

fit: ingest
	$(PIPE) fit $(OUT)/demos_ros1.npz -o $(OUT)/model.json

envelope: $(STAMP)
	@mkdir -p $(OUT)
	$(PIPE) envelope data/box_cloud.ply -o $(OUT)/box_shape.json --reference base

simulate: fit envelope
	$(PIPE) simulate -o $(OUT)/run --trials 20 --model $(OUT)/model.json --shape $(OUT)/box_shape.json \
		--avoidance dynamic --avoidance quasi-static --avoidance none --avoidance cbf

report: simulate
	$(PIPE) report $(OUT)/run -o reports/report.html --model $(OUT)/model.json --demos $(OUT)/demos_ros1.npz \
		--shape $(OUT)/box_shape.json --cloud data/box_cloud.ply --check reports/baseline.json

# the thrown ball (issue 20): its own campaign, report and gate profile (reports/baseline.json "thrown")
thrown: fit envelope
	$(PIPE) simulate -o $(OUT)/thrown --preset thrown --trials 40 --model $(OUT)/model.json \
		--shape $(OUT)/box_shape.json --avoidance dynamic
	$(PIPE) report $(OUT)/thrown -o reports/thrown/report.html --check reports/baseline.json

# ---------------------------------------------------------------- checks
test: $(STAMP)
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

lint: $(STAMP)
	$(VENV)/bin/ruff check pipeline tests benchmarks
	$(VENV)/bin/ruff format --check pipeline tests benchmarks
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format pipeline tests benchmarks
	$(VENV)/bin/ruff check --fix pipeline tests benchmarks

bench: $(STAMP)
	@mkdir -p $(OUT)/bench
	$(PIPE) bench ingest -o $(OUT)/bench/ingest.json
	$(PIPE) bench lasa -o $(OUT)/bench/lasa.json
	$(PIPE) bench envelope -o $(OUT)/bench/envelope.json
	$(PIPE) bench modulation -o $(OUT)/bench/modulation.json
	$(PIPE) bench control -o $(OUT)/bench/control.json
	$(PIPE) bench campaign -o $(OUT)/bench/campaign.json
	$(PIPE) bench campaign --trials 200 -o $(OUT)/bench/campaign200.json

data: $(STAMP)
	$(PY) data/make_samples.py
	$(PY) data/make_cloud.py

clean:
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache
