# Two commands do all the set-up on a machine that has only Python 3.10+:
#   make demo   - creates .venv (pinned deps) and runs section 6 through the ROS 2 node graph
#   make test   - creates .venv and runs ruff and the test suite
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= results/demo

# DDS discovery stays on this machine unless the user chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
# Python caches compiled modules (__pycache__, ignored by git) even where the environment says not to: the
# suite starts about 500 interpreters, and each would compile avc_ros and the test modules again (0.1 s of each
# command's 0.4 s start, 5 s of each pytest worker's collection).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: demo sim chapter test test-fast test-stress lint bench bench-graph bench-montecarlo bench-recording bench-startup bench-udp msd clean

$(STAMP): requirements.txt requirements-dev.txt requirements-ros.txt setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -r requirements.txt -r requirements-dev.txt -r requirements-ros.txt
	$(PY) -m pip install --no-deps -e .
	touch $(STAMP)

demo: $(STAMP)
	rm -rf $(OUT)/bag
	$(VENV)/bin/avc run --params-file config/avc.yaml --out $(OUT)
	$(VENV)/bin/avc identify-msd --params-file config/avc.yaml --out $(OUT)/msd

sim: $(STAMP)
	$(VENV)/bin/avc sim --params-file config/avc.yaml --out results/sim

# the chapter's own scheme (its identifier alone, eq. 23), to reproduce section 6 and Fig. 4 exactly
chapter: $(STAMP)
	$(VENV)/bin/avc sim --params-file config/chapter.yaml --out results/chapter

msd: $(STAMP)
	$(VENV)/bin/avc identify-msd --params-file config/avc.yaml --out $(OUT)/msd

lint: $(STAMP)
	$(VENV)/bin/ruff check avc_ros test bench examples
	$(VENV)/bin/ruff format --check avc_ros test bench examples

# the tests without a ROS graph on one worker per core, then the graph tests one at a time (their timing
# figures are the loop's, on an otherwise idle machine); the status is the worse of the two
test: lint
	@$(PY) -m pytest -q -n auto -m "not graph" test; a=$$?; $(PY) -m pytest -q -m graph test; b=$$?; \
	  [ $$a -eq 0 ] && [ $$b -eq 0 ]

# the in-process tests only (no ROS graph, no subprocesses): seconds, for while you work
test-fast: $(STAMP)
	$(PY) -m pytest -q -n auto -m "not graph and not slow" test

# the graph and slow tests 3 times with a CPU hog on one core: failures by chance, and each test's slowest time
test-stress: $(STAMP)
	$(PY) bench/suite_stress.py --runs 3

bench: $(STAMP)
	$(PY) bench/core_bench.py

bench-graph: $(STAMP)
	$(PY) bench/graph_bench.py

# random benches (issue 26) on the held-out report seed; tune only on development seeds (--seed 1, 2, 3)
bench-montecarlo: $(STAMP)
	OPENBLAS_NUM_THREADS=1 PYTHONPATH=. $(PY) bench/montecarlo.py --seed 2026 --cases 300

bench-recording: $(STAMP)
	$(PY) bench/recording_bench.py

# a whole avc run as a user types it: start-up, run, analysis, figures (issue 28); writes docs/benchmarks.md
bench-startup: $(STAMP)
	$(PY) bench/startup_bench.py

bench-udp: $(STAMP)
	$(PY) bench/udp_bench.py

clean:
	rm -rf $(VENV) results build install log *.egg-info
