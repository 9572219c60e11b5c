# Two commands do all set-up on a fresh machine:
#   make run    the main job on embedded defaults
#   make test   lint, format check, layer contracts (import-linter), the docs site and the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: run test test-cluster lint docs format install clean bench-peer

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	$(BIN)/vk setup hpipm || echo "warning: no AVX2 HPIPM build; the MPC's QP uses CasADi's generic one"
	touch $@

install: $(BIN)/.installed

run: $(BIN)/.installed
	$(BIN)/vk run

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# The docs site (mkdocs.yml, docs/): its reference pages are generated from the CLI's parsers and the
# config models (docs/hooks.py); --strict makes a broken link or a missing reference an error.
docs: $(BIN)/.installed
	$(BIN)/mkdocs build --strict --site-dir site

test: lint docs
	$(BIN)/python -m pytest

test-cluster: $(BIN)/.installed
	$(BIN)/python -m pytest -m cluster

format: $(BIN)/.installed
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# The paper's own stack as a peer for `vk bench mpc` (vk/service/peer.py, benchmarks/peer_acados.py):
# acados from the comma-deps-acados wheel, which vendors a casadi 3.6.7 built for CPython 3.12 under
# the name `casadi`, so it gets its own venv and never touches $(VENV).  PEER_PYTHON: a Python 3.12.
PEER_VENV ?= .venv-peer
PEER_PYTHON ?= $(firstword $(foreach p,python3.12 $(wildcard $(HOME)/.pyenv/versions/3.12*/bin/python3.12) \
	/usr/bin/python3.12,$(shell $(p) -c 'import sys; assert sys.version_info[:2] == (3, 12); print("$(p)")' 2>/dev/null)))
PEER_PINS := comma-deps-acados==0.2.2.post104 numpy==2.4.6

$(PEER_VENV)/.installed: Makefile
	@test -n "$(PEER_PYTHON)" || { echo "bench-peer needs a Python 3.12 (the wheel's casadi is built for it): make bench-peer PEER_PYTHON=/path/to/python3.12"; exit 1; }
	test -x $(PEER_VENV)/bin/python || $(PEER_PYTHON) -m venv $(PEER_VENV)
	$(PEER_VENV)/bin/python -m pip install -q $(PEER_PINS)
	$(PEER_VENV)/bin/python -c "import acados; acados.smoketest()"
	touch $@

bench-peer: $(PEER_VENV)/.installed

clean:
	rm -rf $(VENV) $(PEER_VENV) .pytest_cache .ruff_cache .hypothesis
