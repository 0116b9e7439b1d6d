# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create .venv (if needed) and install the project into it, editable, with pinned dependencies.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-parallel bench install clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/nsa demo --out out/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The same suite in two passes (docs/TESTING.md): the tests that do not run against the wall clock
# on two workers, a module's tests on one worker (its module fixtures built once); then the ones
# marked serial alone. Both run; the target fails when either does. Not yet `make test`: a worker
# crashes today on a report holding a non-UTF-8 file name (docs/TESTING.md, Session 30: T); after
# that fix, three green runs in a row on the 2-core machine.
test-parallel: $(STAMP)
	@status=0; \
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not serial" || status=$$?; \
	$(BIN)/python -m pytest -q -m serial || status=$$?; \
	exit $$status

bench: $(STAMP)
	$(BIN)/nsa bench --json out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
