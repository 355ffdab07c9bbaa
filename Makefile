# youbot-hil: the two quick-start commands are `make demo` and `make test`.
# Every target creates the virtual environment it needs (.venv) on a fresh machine.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SRC    := youbot_hil firmware_sim tests benchmarks examples

.PHONY: venv demo test test-unit test-vcan lint bench bench-quick clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# the embedded default: emulator + daemon + recorder on this machine, the paper's circle
demo: $(STAMP)
	$(BIN)/youbot-hil demo

lint: $(STAMP)
	$(BIN)/ruff check $(SRC)
	$(BIN)/ruff format --check $(SRC)
	$(BIN)/mypy
	$(BIN)/lint-imports

# both tiers: everything on loopback, then the vcan tier (native vcan0, else a VM, else a loud skip)
test: lint test-unit test-vcan

test-unit: $(STAMP)
	$(BIN)/pytest -m "not vcan"

test-vcan: $(STAMP)
	$(BIN)/python tests/vcan_tier.py

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run_all

bench-quick: $(STAMP)
	$(BIN)/python -m benchmarks.run_all --quick

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache build *.egg-info
