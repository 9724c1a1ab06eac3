# Two commands do all the set-up on a fresh machine (Python 3.11 or 3.12):
#   make run    set up the venv and run the main job (default scenario)
#   make test   set up the venv and run lint + the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SCENARIO ?= q2
OUT ?= runs/$(SCENARIO)

# DDS hygiene: discovery stays on this host; a domain of our own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 77

.PHONY: venv run test lint bench clean

venv: $(VENV)/.installed

$(VENV)/.installed: setup.py setup.cfg package.xml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[ros,test]'
	touch $@

run: venv
	$(BIN)/trajstab run $(SCENARIO) --out $(OUT)

lint: venv
	$(BIN)/ruff check trajstab_ros test

test: lint
	$(BIN)/python -m pytest

bench: venv
	$(BIN)/trajstab bench

clean:
	rm -rf $(VENV) build install log runs .pytest_cache
