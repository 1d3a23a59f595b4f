# Two commands for a newcomer: `make lab` and `make test`. Each sets itself up on a fresh machine.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
PORT ?= 8888

# Offline by construction: nothing downloads weights from a hub at run time.
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
# Use DSSAT's public files beside the checkout when the user has not named a folder.
ifeq ($(strip $(LMAG_DSSAT_DATA)),)
ifneq ($(wildcard ../shared/dssat),)
export LMAG_DSSAT_DATA := $(abspath ../shared/dssat)
endif
endif

.PHONY: setup lab test demo lint bench test-browser clean

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	@# Keep a torch the user put in .venv (e.g. a CUDA build); otherwise the CPU build, not gigabytes of CUDA.
	@$(PY) -c "import torch" 2>/dev/null || $(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev]'
	@touch $@

setup: $(VENV)/.installed

# Jupyter's token stays on (on a shared teaching server anyone reaching the port would run code as you):
# open the URL with ?token=... that Jupyter prints, or set a password with `jupyter lab password`.
# A class's lab opens quiet: no "notified about Jupyter news?" prompt, no news or update fetched
# (lab/jupyterlab/overrides.json sets the notification defaults; a user's own setting still wins).
LAB_QUIET = --LabApp.app_settings_dir=$(CURDIR)/lab/jupyterlab --LabApp.news_url=None \
	  --LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate
lab: setup
	@echo "JupyterLab on port $(PORT): open the http://127.0.0.1:$(PORT)/lab?token=... URL printed below (Ctrl-C to stop)"
	$(VENV)/bin/jupyter lab --no-browser --ip=127.0.0.1 --port=$(PORT) \
	  --ServerApp.root_dir=notebooks $(LAB_QUIET) $(if $(filter 0,$(shell id -u)),--allow-root)

lint: setup
	$(VENV)/bin/ruff check .

test: lint
	$(VENV)/bin/python -m pytest -q
	@$(MAKE) --no-print-directory test-browser

demo: setup
	@mkdir -p build
	$(VENV)/bin/papermill -k python3 notebooks/00_quickstart.ipynb build/00_quickstart.ipynb
	@echo "Executed notebook written to build/00_quickstart.ipynb"

bench: setup
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/lm_update.py
	$(PY) benchmarks/train_throughput.py

# JupyterLab in headless Chromium (Debian's package; Playwright never downloads a browser).
test-browser: setup
	@if ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian's chromium for the browser test"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null); \
	  elif [ -n "$$CI" ]; then echo "chromium is missing and cannot be installed" >&2; exit 1; \
	  else echo "browser test skipped: install chromium (apt-get install chromium) to run it"; exit 0; fi; \
	fi
	bash tests/browser/run_browser_test.sh

clean:
	rm -rf build .pytest_cache
