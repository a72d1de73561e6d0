# Two entry points: `make demo` runs the main job, `make test` runs the whole suite.
# `make docs` builds the documentation site into docs/_build/html (QUICK=1: the tutorials'
# short runs, what CI builds). Each creates (or reuses) a local virtual environment in .venv and install what they need.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out

.PHONY: demo test lint typecheck docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

$(VENV)/.installed-docs: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	touch $@

demo: $(VENV)/.installed-run
	$(BIN)/backlash-mpc reproduce --out $(OUT)/reproduce --force

lint: $(VENV)/.installed-test
	$(BIN)/ruff check src tests
	$(BIN)/mypy

test: $(VENV)/.installed-test lint
	$(BIN)/python -m pytest -q -n 2

# -W: every warning is an error (nitpicky: every reference to our own names must resolve);
# the gallery runs the tutorials; check_links.py checks every internal link of the built site.
QUICK ?= 0
docs: $(VENV)/.installed-docs
	rm -rf docs/_build/html docs/auto_tutorials docs/reference/generated
	BACKLASH_MPC_DOCS_QUICK=$(QUICK) MPLBACKEND=Agg $(BIN)/python -m sphinx -W --keep-going -n -q \
		-b html docs docs/_build/html
	$(BIN)/python docs/_ext/check_links.py docs/_build/html

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache docs/_build docs/_generated docs/auto_tutorials docs/reference/generated
