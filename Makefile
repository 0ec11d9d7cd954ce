# Two commands set everything up: `make test` and `make run`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# two test processes on the two cores (pytest-xdist); PYTEST_ARGS= runs in one
PYTEST_ARGS ?= -n 2

.PHONY: run test bench tensorboard clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(PY) train.py +experiment=cmaes_few $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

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
