# Two commands do all the set-up on a fresh machine:
#   make dry-run   fly the virtual swarm through the whole stack and write logs/<timestamp>.mcap
#   make test      run the whole test suite (what .ci/run calls)
# Each creates the virtual environment when it is missing.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: dry-run test bench venv clean

# The GP's matrices are small (40x40): a multithreaded BLAS only adds contention (measured up to 5x
# slower under pytest -n 2), and torch is told its own thread count.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

venv: $(STAMP)

$(STAMP): pyproject.toml setup.py constraints-cpu.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints-cpu.txt -e '.[test]'
	touch $(STAMP)

dry-run: $(STAMP)
	$(BIN)/cfswarm dry-run

# pytest's exit code 5 (no tests collected) fails here like any other failure.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

bench: $(STAMP)
	for script in bench/*.py; do $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
