# The two commands of the README. Each runs the bootstrap first (seconds when nothing changed).
#   make demo   set up, then run the simulated end-to-end calibration
#   make test   set up, then run every test in test/ (PYTEST_ARGS='-k lint' to select)

VENV := $(CURDIR)/.venv
PYTHON := $(VENV)/bin/python

# The venv is the ROS 2 prefix here (what sourcing setup.bash does on a regular install).
export AMENT_PREFIX_PATH := $(VENV)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: bootstrap demo test

bootstrap:
	bash scripts/bootstrap.sh

demo: bootstrap
	$(VENV)/bin/prs3-calib demo

test: bootstrap
	$(PYTHON) -m pytest $(PYTEST_ARGS)
