# Two commands do all the set-up on a fresh machine (Python 3.11 or 3.12):
#   make run    set up the venv and run the main job (default scenario)
#   make test   set up the venv and run lint + the test suite
# make ros-tools adds the ROS 2 CLI and launch (test tooling) to the venv; CI runs it first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SCENARIO ?= q2
OUT ?= runs/$(SCENARIO)
# Wheels of the ROS 2 Jazzy CLI and launch (ros2 run/launch/param/topic), beside the repo.
ROS_TOOLS ?= ../shared/ros-tools

# DDS hygiene: discovery stays on this host; a domain of our own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 77

.PHONY: venv ros-tools run test lint bench clean

venv: $(VENV)/.installed $(VENV)/.compiled

$(VENV)/.installed: setup.py setup.cfg package.xml pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[ros,sweep,live,test]'
	touch $@ $(VENV)/.compiled

# The install compiles the per-step modules with mypyc (setup.py); after one of them is
# edited the package runs their Python source (trajstab_ros/core/build.py) until this
# rebuilds them.
$(VENV)/.compiled: $(wildcard trajstab_ros/core/*.py) trajstab_ros/bag/recording.py | $(VENV)/.installed
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

# Not dependencies of the package: the tests that drive it with the real tools skip without
# them (and fail under CI=true). psutil is a ros2cli requirement its wheel does not declare.
ros-tools: $(VENV)/.ros-tools

$(VENV)/.ros-tools: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet osrf-pycommon lark psutil
	$(BIN)/python -m pip install --quiet --no-deps $(ROS_TOOLS)/*.whl
	touch $@

run: venv
	$(BIN)/trajstab run $(SCENARIO) --out $(OUT)

lint: venv
	$(BIN)/ruff check trajstab_ros test launch

test: lint
	$(BIN)/python -m pytest

bench: venv
	$(BIN)/trajstab bench

clean:
	rm -rf $(VENV) build install log runs .pytest_cache
