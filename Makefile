# The two commands of the README: `make demo` (main job) and `make test` (tests).
# Everything else is set up from nothing by `make setup`, which both run first.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
PACKAGES := positioner_msgs positioner_runtime positioner_sim positioner_controller positioner_autotune positioner_bags positioner_lab positioner_bringup
# Every file colcon installs from; a change to any of them rebuilds.
SOURCES := $(shell find $(PACKAGES) -type f -not -path '*/__pycache__/*' -not -name '*.pyc' 2>/dev/null)
BUILD_STAMP := install/.positioner_build_stamp
VENV_STAMP := $(VENV)/.positioner_requirements_stamp
RUN := source ./env.sh &&

.PHONY: setup browser demo test lint format bench clean distclean

setup: $(BUILD_STAMP) browser

# The HMI's browser test drives Debian's chromium through Playwright (whose own browser download
# is not reachable here), so chromium is installed where it can be: as root, with apt-get, when it
# is absent. It never fails the setup: without chromium that test skips saying why (fails in CI).
browser:
	@if ! command -v chromium >/dev/null && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  apt-get install -y -q chromium >/dev/null 2>&1 || \
	  { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/dev/null 2>&1; } || \
	  echo 'make setup: chromium not installed (apt-get failed): the HMI browser test will skip'; \
	fi

$(VENV_STAMP): requirements.txt scripts/install_requirements.sh scripts/fix_ros_cmake_paths.py
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	scripts/install_requirements.sh $(VPY)
	$(VPY) scripts/fix_ros_cmake_paths.py $(VENV)
	touch $@

$(BUILD_STAMP): $(VENV_STAMP) $(SOURCES)
	source $(VENV)/bin/activate && \
	  export AMENT_PREFIX_PATH=$$VIRTUAL_ENV CMAKE_PREFIX_PATH=$$VIRTUAL_ENV && \
	  colcon --log-base log build --base-paths $(PACKAGES) --event-handlers console_direct- \
	    --cmake-args -DPython3_EXECUTABLE=$$VIRTUAL_ENV/bin/python -DBUILD_TESTING=OFF
	touch $@

demo: setup
	$(RUN) positioner demo

# Every test on both cores (pytest-xdist); the tests that share a module's cell go to one worker
# together (test/conftest.py), and each worker has a ROS domain of its own. The ROS tests hold
# beside a busy core, which the other worker is; those that need the other core idle (marker
# `alone`) run after. Both parts run, whichever fails.
test: lint setup
	status=0; \
	$(RUN) pytest test -m 'not alone' -n 2 --dist loadgroup || status=$$?; \
	$(RUN) pytest test -m alone || status=$$?; \
	exit $$status

# ruff (pinned in requirements.txt, configured in ruff.toml): pyflakes' and pycodestyle's checks,
# line length 99, and the formatter's layout.
lint: $(VENV_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(VENV_STAMP)
	$(VENV)/bin/ruff format .

bench: setup
	$(RUN) python benchmarks/run_all.py

clean:
	rm -rf build install log demo_output

distclean: clean
	rm -rf $(VENV)
