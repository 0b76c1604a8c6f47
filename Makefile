# The two set-up-and-run commands of the README: `make demo` and `make test`.
# Each creates .venv on first use (and again when pyproject.toml changes).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test bench soak lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/hil demo

# The Node.js reader of the recordings tests (@mcap/core, the reference MCAP library in
# TypeScript), installed into the venv when npm exists; without it that one check is skipped.
NODE_DIR := $(VENV)/node
NODE_STAMP := $(NODE_DIR)/.installed-stamp
NODE_PACKAGES := @mcap/core@2 fzstd@0.1 @foxglove/rosmsg@5 @foxglove/rosmsg2-serialization@3 \
	@foxglove/ws-protocol@0.8 ws@8

$(NODE_STAMP): $(STAMP)
	@if command -v npm >/dev/null 2>&1; then \
		npm install --silent --no-audit --no-fund --prefix $(NODE_DIR) $(NODE_PACKAGES) \
			&& touch $(NODE_STAMP) \
			|| echo "npm install failed: the @mcap/core check of tests/recordings will be skipped"; \
	else \
		echo "npm not found: the @mcap/core check of tests/recordings will be skipped"; \
	fi

test: $(STAMP) $(NODE_STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

soak: $(STAMP)
	$(BIN)/python -m pytest -q -s -m soak

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python scripts/check_layers.py
	$(BIN)/mypy interfaces runtime physics dp_service plant_service ardusub_sim bridge recordings hil

clean:
	rm -rf $(VENV) build *.egg-info
