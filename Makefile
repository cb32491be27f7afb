# The README's commands. Every target installs what it needs into .venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3
ARGS ?=

.PHONY: demo test test-fast lint format bench measure clean lock

# Installs follow constraints.txt (every version pinned), so that a new release upstream cannot break a
# fresh clone; `make lock` rewrites it from what .venv holds.
PIP := $(PY) -m pip install -q -c constraints.txt

$(VENV)/.base: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) -e .
	touch $@

$(VENV)/.dev: $(VENV)/.base
	$(PIP) -e '.[dev]'
	touch $@

lock: $(VENV)/.dev
	{ sed -n '1,2p' constraints.txt; $(PY) -m pip freeze --exclude-editable | grep -v '^#'; \
	  echo "pip==$$($(PY) -m pip --version | cut -d' ' -f2)"; } > constraints.txt.new
	mv constraints.txt.new constraints.txt

demo: $(VENV)/.base
	$(VENV)/bin/edgefleet demo $(ARGS)

# Everything: the unit, integration and e2e layers (tests/conftest.py), under 20 minutes on 2 cores.
test: $(VENV)/.dev
	$(PY) -m pytest $(ARGS)

# The unit layer only: no network, no subprocess (its guard enforces it), under 90 s: on both cores, one
# torch thread per worker (two workers with two threads each would fight over two cores).
test-fast: $(VENV)/.dev
	OMP_NUM_THREADS=1 $(PY) -m pytest tests/unit -q -n 2 --dist worksteal $(ARGS)

lint: $(VENV)/.dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: $(VENV)/.dev
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(VENV)/.dev
	$(VENV)/bin/edgefleet bench plan --limit 100 --slow-sample 30 --table1-problems 4 --out docs/benchmarks
	$(VENV)/bin/edgefleet bench batching --repeats 3 --out docs/benchmarks
	$(VENV)/bin/edgefleet bench control --json docs/benchmarks/control.json
	$(VENV)/bin/edgefleet bench tick --json docs/benchmarks/tick.json
	$(VENV)/bin/edgefleet bench fleet --robots 10,25,50,100 --duration 60 --pose-rate-hz 10 --out docs/benchmarks
	$(VENV)/bin/edgefleet bench throughput --robots 10,25 --duration-min 2 --json docs/benchmarks/throughput.json --out docs/benchmarks
	$(VENV)/bin/edgefleet bench callbacks --json docs/benchmarks/callbacks.json
	$(VENV)/bin/edgefleet bench history --json docs/benchmarks/history.json
	$(VENV)/bin/edgefleet sim --path straight --seeds 10 --json docs/benchmarks/tracking-straight.json --plot docs/benchmarks/tracking-straight.png
	$(VENV)/bin/edgefleet sim --path s-curve --speed 0.5 --rate 20 --noise-v 0.05 --noise-w 0.1 --slip 0.3 --slip-tau 1.0 --seeds 10 --json docs/benchmarks/tracking-s-curve.json --plot docs/benchmarks/tracking-s-curve.png
	$(VENV)/bin/edgefleet bench bends --json docs/benchmarks/bends.json
	$(VENV)/bin/edgefleet bench versions --json docs/benchmarks/versions.json

measure: $(VENV)/.base
	$(VENV)/bin/edgefleet measure --robots 4 --duration 20 --modes edge,central --delays-ms 0,50,200 --out docs/measurements $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
