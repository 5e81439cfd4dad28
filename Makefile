# motioncal: the two commands a new machine needs are `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/motioncal demo

# One BLAS thread per process: the tests run servers and emulators beside the solver on
# 2 cores, where threaded OpenBLAS made single SVDs up to 100x slower.
# Two pytest-xdist workers, one test file each at a time (module fixtures such as the UR
# emulator start once per file): many tests wait on emulators, servers and real-time
# motions, and the other worker computes meanwhile. Whole suite on 2 cores, one process
# -> two workers: 207 s -> 158 s on a lightly loaded machine (load average 1-5), 556 s ->
# 334-405 s beside other test runs (load average 8-12).
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -n 2 --dist loadfile

BENCHES := affine_accuracy solve_speed stereo_accuracy planner routine service compare
# the refinement's speed against calibrateCamera, and against the solver before issue 14
REFINE_BEFORE ?= eba158f

bench: $(STAMP)
	for b in $(BENCHES); do echo "== bench/$$b.py"; $(PY) bench/$$b.py || exit 1; done
	echo "== bench/service.py --echo"; $(PY) bench/service.py --echo
	echo "== bench/refine_speed.py"; OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) bench/refine_speed.py --today $(REFINE_BEFORE)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
