# The README's contract: `make demo` and `make test` work from a clean clone.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_SECONDS ?= 20

.PHONY: demo test lint bench clean venv firmware-test vectors

venv: $(STAMP)

# Re-install when the package's metadata changes; bootstrap python3-venv on Debian if missing.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || scripts/bootstrap-python
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@$(BIN)/rerun analytics disable >/dev/null 2>&1 || true
	@touch $@

demo: $(STAMP)
	@scripts/system-deps demo
	@if [ -z "$$HEADLESS" ] && { [ -n "$$DISPLAY" ] || [ -n "$$WAYLAND_DISPLAY" ]; }; then \
	  $(BIN)/rig run --emulate sway --duration $(DEMO_SECONDS) --viewer --record demo.rigcap; \
	else \
	  $(BIN)/rig run --emulate sway --duration $(DEMO_SECONDS) --rrd demo.rrd --record demo.rigcap; \
	fi

test: $(STAMP)
	@scripts/system-deps test
	$(BIN)/ruff check rig tests
	$(BIN)/python -m pytest -q
	$(MAKE) --no-print-directory firmware-test

# The C core's host tests (CMocka, ASan+UBSan) and, where clang has libFuzzer, ~10 s of fuzzing.
FW_BUILD := firmware/build/host
firmware-test:
	cmake -S firmware -B $(FW_BUILD) -DCMAKE_BUILD_TYPE=Debug
	cmake --build $(FW_BUILD) -j
	cd $(FW_BUILD) && ctest --output-on-failure

# Regenerate the golden protocol vectors (protocol/vectors/README.md).
vectors: $(STAMP)
	$(BIN)/python protocol/vectors/generate.py

lint: $(STAMP)
	$(BIN)/ruff check rig tests
	$(BIN)/ruff format --check rig tests

bench: $(STAMP)
	$(BIN)/python -m pytest -q tests/bench -p no:cacheprovider -s

clean:
	rm -rf $(VENV) demo.rrd demo.rigcap .pytest_cache
