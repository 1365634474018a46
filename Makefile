SHELL=/bin/bash
LINT_PATHS=sb3_qtopt/ excavation_env/ tests/ benchmarks/ docs/conf.py setup.py _sb3_qtopt_autoload.py

# The default suite (slow tests excluded, see setup.cfg); `make pytest-slow` runs the long ones.
pytest:
	python -m pytest

pytest-slow:
	python -m pytest -m slow

type:
	mypy ${LINT_PATHS}

lint:
	ruff check ${LINT_PATHS}
	ruff format --check ${LINT_PATHS}

format:
	ruff check --select I --fix ${LINT_PATHS}
	ruff format ${LINT_PATHS}

check-codestyle: lint

commit-checks: format type lint

# The docs need the docs extra (pip install ".[docs]"); PYTHON is the active venv's python, else .venv's, else python
PYTHON ?= $(if $(VIRTUAL_ENV),python,$(if $(wildcard .venv/bin/python),.venv/bin/python,python))
doc:
	@$(PYTHON) -c "import sphinx, myst_parser, sphinx_rtd_theme" 2>/dev/null || \
		{ echo 'make doc: $(PYTHON) has no Sphinx: pip install ".[docs]" into it first (or PYTHON=/path/to/python make doc)'; exit 1; }
	$(PYTHON) -m sphinx -W --keep-going -b html docs docs/_build/html
	@echo "Wrote docs/_build/html/index.html"

clean:
	rm -rf build dist docs/_build *.egg-info .pytest_cache .mypy_cache .ruff_cache

.PHONY: pytest pytest-slow type lint format check-codestyle commit-checks doc clean
