# Two commands on a fresh machine: `make demo` (set up + plan the demo scene), `make test` (set up + tests).
VENV ?= .venv
PYTHON ?= python3
BIN = $(VENV)/bin

.PHONY: demo test lint setup clean notebooks docs

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test,docs]"
	touch $@

setup: $(BIN)/.installed

demo: setup
	$(BIN)/planner demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	OMP_NUM_THREADS=1 $(BIN)/pytest

# the documentation site (mkdocs.yml, pages in docs/) into out/site; --strict: a broken link or reference fails
docs: setup
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -d out/site

# the walkthroughs, executed in clean kernels and written back with their figures (+ docs/notebook_*.png)
notebooks: setup
	OMP_NUM_THREADS=1 $(BIN)/python notebooks/run.py

clean:
	rm -rf $(VENV) out .pytest_cache
