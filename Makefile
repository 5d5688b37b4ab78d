# finger: build, test and report. Needs only Python >= 3.11 with venv and pip.
#   make test     run the fast test suite (slow studies are skipped)
#   make report   regenerate the report under outputs/
#   make bench    run the benchmarks
#   make clean    remove caches and build artefacts; `make distclean` also the venv

PYTHON ?= python3
VENV ?= .venv
STAMP := $(VENV)/.installed

.PHONY: install test report bench clean distclean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --upgrade pip
	$(VENV)/bin/python -m pip install -e ".[test,mujoco]"
	touch $@

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

report: $(STAMP)
	$(VENV)/bin/finger report

bench: $(STAMP)
	$(VENV)/bin/python -m bench

clean:
	find . -path ./$(VENV) -prune -o -type d -name __pycache__ -print0 | xargs -0 rm -rf
	find . -path ./$(VENV) -prune -o -type f \( -name '*.nbi' -o -name '*.nbc' \) -print0 | xargs -0 rm -f
	rm -rf .pytest_cache build dist *.egg-info

distclean: clean
	rm -rf $(VENV)
