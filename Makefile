# cartpole_ros: set up the venv, run the demo, run the tests.
#   make demo   - sets everything up and runs the main job
#   make test   - sets everything up and runs the tests (PYTEST_ARGS="-k foo" to filter; PYTEST_WORKERS=1 serial)
#   make soak   - the soak tier: the long and repeated real-time runs (docs/testing.md)
#   make setup  - only the set-up (idempotent; re-runs pip when requirements.txt or setup.py change)
#   make clean  - remove build artefacts;  make distclean - also remove .venv

# Never start a ROS process that discovers beyond this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

PYTHON ?= python3
VENV ?= .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp
# The independent Foxglove WebSocket client of test/test_view_live.py (Node >= 20, npm).
JS_DIR := test/js
JS_STAMP := $(JS_DIR)/node_modules/.stamp
PYTEST_ARGS ?=
# `make test` runs its tests in this many pytest-xdist worker processes (docs/testing.md: two on a 2-core
# machine; each real-time check tolerates the other worker's test beside it), then the few marked `alone`
# (not yet robust beside another running graph or its load: issue 25) one at a time.  `make soak` runs one at a time.
PYTEST_WORKERS ?= 2
# the files holding `alone` tests: the second run collects only these (all 70 files take ~7 s to collect)
ALONE_FILES = $(shell grep -l '^@pytest.mark.alone' test/test_*.py)
# The main job run by `make demo`; switch to e.g. `$(VENV)/bin/cartpole launch ...` later.
DEMO_CMD ?= $(VENV)/bin/cartpole launch --duration 12 --reference-step 0.5@3 --summary

MIN_PY := 3.11
PYCHECK := import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)

.PHONY: all setup test soak demo clean distclean
.DEFAULT_GOAL := demo

setup: $(STAMP) $(JS_STAMP)
	@$(VPY) -m cartpole_ros.core.ament_env --prefix $(VENV) --quiet

$(JS_STAMP): $(JS_DIR)/package.json $(JS_DIR)/package-lock.json
	@if ! command -v npm >/dev/null 2>&1; then \
	  echo "error: npm not found; the live-view test needs Node.js >= 20 and npm (on Debian: apt-get install nodejs npm)" >&2; exit 1; \
	fi
	cd $(JS_DIR) && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@set -e; \
	if [ ! -x "$(VPY)" ]; then \
	  if ! command -v "$(PYTHON)" >/dev/null 2>&1; then \
	    echo "error: '$(PYTHON)' not found; cartpole_ros needs Python >= $(MIN_PY) (make PYTHON=/path/to/python3.11)" >&2; exit 1; \
	  fi; \
	  if ! "$(PYTHON)" -c '$(PYCHECK)'; then \
	    echo "error: cartpole_ros needs Python >= $(MIN_PY), but $(PYTHON) is $$("$(PYTHON)" --version 2>&1); run: make PYTHON=/path/to/python3.11 $(MAKECMDGOALS)" >&2; exit 1; \
	  fi; \
	  echo "creating $(VENV) with $$("$(PYTHON)" --version 2>&1)"; \
	  "$(PYTHON)" -m venv "$(VENV)" || { echo "error: '$(PYTHON) -m venv' failed (on Debian: apt-get install python3-venv)" >&2; exit 1; }; \
	fi; \
	if ! "$(VPY)" -c '$(PYCHECK)'; then \
	  echo "error: $(VENV) runs $$("$(VPY)" --version 2>&1); cartpole_ros needs Python >= $(MIN_PY): make distclean, then make PYTHON=/path/to/python3.11 setup" >&2; exit 1; \
	fi
	$(VPY) -m pip install -q -r requirements.txt
	$(VPY) -m pip install -q -e . --no-deps
	@touch $(VENV)/COLCON_IGNORE
	@touch $@

test: setup
	$(VPY) -m pytest -q -n $(PYTEST_WORKERS) -m "not soak and not alone" test $(PYTEST_ARGS)
	@# exit status 5: a PYTEST_ARGS filter left none of the `alone` tests
	$(VPY) -m pytest -q -m "alone and not soak" $(or $(ALONE_FILES),test) $(PYTEST_ARGS) || [ $$? -eq 5 ]

soak: setup
	$(VPY) -m pytest -q -m soak test $(PYTEST_ARGS)

demo: setup
	$(DEMO_CMD)

all: test

clean:
	rm -rf build install log .pytest_cache *.egg-info $(STAMP)
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV) $(JS_DIR)/node_modules
