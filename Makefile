# Two commands set everything up: `make test` and `make run`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# two test processes on the two cores (pytest-xdist; an idle one steals queued tests); PYTEST_ARGS= runs in one
PYTEST_ARGS ?= -n 2 --dist worksteal

.PHONY: run test test-compiled fuzz bench tensorboard clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(PY) train.py +experiment=cmaes_few $(ARGS)

# every test but those that compile the servo kernel (test-compiled: minutes of torch.compile on a cold cache)
test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS) -m "not compiled"

test-compiled: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS) -m compiled

# the file readers fuzzed on purpose: fresh random damage, 10,000 genome files and 2,000 checkpoints (minutes)
FUZZ_GENOMES     ?= 10000
FUZZ_CHECKPOINTS ?= 2000
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz EANT_FUZZ_GENOMES=$(FUZZ_GENOMES) EANT_FUZZ_CHECKPOINTS=$(FUZZ_CHECKPOINTS) \
		$(PY) -m pytest -p no:cacheprovider tests/test_fuzz.py

bench: $(STAMP)
	$(PY) -m bench

# localhost only unless asked: make tensorboard HOST=0.0.0.0 (every interface), PORT=, LOGDIR=
HOST   ?= localhost
PORT   ?= 6006
LOGDIR ?= outputs

tensorboard: $(STAMP)
	$(VENV)/bin/tensorboard --logdir $(LOGDIR) --host $(HOST) --port $(PORT)

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis build *.egg-info
