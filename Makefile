# Two commands (see README): `make reproduce` and `make test`.
# Each creates the virtual environment .venv when it is missing.
PYTHON ?= python3
VENV   ?= .venv
PROFILE ?= paper
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# test workers (pytest-xdist): one per core; groups keep each module and the notebooks together
# (conftest.py). XDIST= runs the suite in one process.
XDIST  ?= -n auto --dist loadgroup --no-loadscope-reorder

.PHONY: reproduce test test-avx2 lint venv clean-data

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -e '.[test,ray]'
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (replication)"
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/python -m replication reproduce --profile $(PROFILE)

lint: $(STAMP)
	$(BIN)/ruff check replication tests scripts conftest.py

test: $(STAMP) lint
	$(BIN)/python -m pytest $(XDIST) tests --nbval-lax --nbval-kernel-name python3 $(sort $(wildcard notebooks/[0-9][0-9]_*.ipynb))

# the processor-sensitive tests (marker numerics) again, under the variables that make any x86-64
# processor with AVX2 take an AVX2-only processor's kernels (replication.agents.numerics.AVX2_FAMILY)
test-avx2: $(STAMP)
	$(BIN)/python -m replication.agents.numerics --avx2 -- $(BIN)/python -m pytest -m numerics tests

clean-data:
	rm -rf data/scenarios data/runs data/baseline data/validation data/calibration data/evaluation
