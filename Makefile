# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create .venv (if needed) and install the project into it, editable, with pinned dependencies.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-one-pass bench install clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/nsa demo --out out/demo

# The suite in two passes (docs/TESTING.md): every test that does not run against the wall clock on
# two pytest-xdist workers, a module's tests on one worker (its module fixtures built once); then
# the ones marked serial (tests/realtime.py) alone. Both run; the target fails when either does.
test: $(STAMP)
	@status=0; \
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not serial" || status=$$?; \
	$(BIN)/python -m pytest -q -m serial || status=$$?; \
	exit $$status

# The same suite in one pass, one test at a time (what `make test` was before session 31).
test-one-pass: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/nsa bench --json out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
