# Two commands for a fresh machine (README): `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-test

export MUJOCO_GL ?= egl

.PHONY: demo test venv clean screenshot

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m controller.cli.demo

# The suite in TEST_JOBS processes (pytest-xdist; CI has 2 cores). TEST_JOBS=0 runs it in this one.
TEST_JOBS ?= 2

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_JOBS)

# The README's browser screenshot (docs/browser.png), taken by the page test itself.
screenshot: $(STAMP)
	mkdir -p docs
	GIMBAL_SCREENSHOT=docs/browser.png $(PY) -m pytest -q tests/web/test_view_page.py -k slider
