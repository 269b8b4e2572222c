# Two commands do all the set-up on a fresh machine:  make demo  and  make test.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
SUDO   := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)
# Debian packages the tests need: pdftoppm (PDF -> pixels), PrusaSlicer's command line and chromium (the
# browser tests of ram view, driven by playwright).
DEBS   := poppler-utils prusa-slicer chromium

.PHONY: demo test test-fast debs clean bench pyc kernels

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

debs:
	@if ! command -v pdftoppm >/dev/null || ! command -v prusa-slicer >/dev/null || ! command -v chromium >/dev/null; then \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $(DEBS) >/dev/null; \
	fi

# Byte-compiled once here, so every `ram` command starts without compiling its sources (where
# PYTHONDONTWRITEBYTECODE is set, Python would otherwise recompile them on every run).
pyc: $(STAMP)
	$(PY) -m compileall -q ramdesign mapper estimator

# numba's machine code for every kernel, compiled once on a short simulated run (about a minute on a fresh
# machine, seconds after): no command's first run pays for it, and no demo reports it as mapping time.
kernels: pyc
	$(PY) -m mapper.warm

demo: $(STAMP) kernels
	mkdir -p outputs
	$(VENV)/bin/ram demo --out outputs/demo --force

test: $(STAMP) debs kernels
	$(PY) -m pytest -q -n 2 --dist loadfile

# The inner loop: everything but the tests marked slow (CAD, rendered videos, PDFs), under a minute.
test-fast: $(STAMP) kernels
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not slow"

bench: $(STAMP) kernels
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) outputs/demo .pytest_cache
