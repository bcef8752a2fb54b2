# Two commands for a newcomer: `make demo` and `make test`. Both create .venv when it is
# missing or when requirements-dev.txt / setup.py changed, and skip the install otherwise.
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-$(shell cat requirements-dev.txt setup.py | sha256sum | cut -c1-16)
BIN := $(VENV)/bin
PYTEST_ARGS ?=

.PHONY: venv test test-fast demo bench reproduce clean

venv: $(STAMP)

$(STAMP): requirements-dev.txt setup.py
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements-dev.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@rm -f $(VENV)/.installed-*
	@touch $@

test: venv
	$(BIN)/python -m pytest test $(PYTEST_ARGS)

# The inner loop: no DDS, no slow test, both cores (pytest-xdist).
test-fast: venv
	$(BIN)/python -m pytest test -q -m 'not ros and not slow' -n 2 -p no:cacheprovider $(PYTEST_ARGS)

demo: venv
	$(BIN)/gfe demo

bench: venv
	$(BIN)/gfe bench features
	$(BIN)/gfe bench sim
	$(BIN)/gfe bench node

reproduce: venv
	$(BIN)/gfe reproduce --out results/full

clean:
	rm -rf $(VENV) build install log *.egg-info
