# human_limits: make setup | run | test | bench | stress | clean
#   make test PYTEST_ARGS='-k kinematics -x'
#   make stress STRESS_ARGS='--clients 8 --seconds 60'
# The venv is .venv/ at the repository root unless HUMAN_LIMITS_VENV says otherwise.

SHELL := /bin/bash
ROOT := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
VENV := $(abspath $(or $(HUMAN_LIMITS_VENV),$(ROOT)/.venv))
export HUMAN_LIMITS_VENV := $(VENV)
# Let the venv's python set its own LD_LIBRARY_PATH (the ROS wheels' hook).
unexport _ROS_WHEELS_BOOTSTRAP_COMPLETE

PYTEST_ARGS ?=
RUN_ARGS ?=
BENCH_ARGS ?=
STRESS_ARGS ?=

.PHONY: setup run test bench stress clean

setup:
	@bash "$(ROOT)/scripts/setup.sh"

run: setup
	cd "$(ROOT)" && "$(VENV)/bin/human_limits_node" --ros-args \
		--params-file config/human_limits.yaml $(RUN_ARGS)

# ruff first, pytest last (its summary is the closing line); fails if either fails.
test: setup
	@cd "$(ROOT)" && export ROS_AUTOMATIC_DISCOVERY_RANGE="$${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"; \
	ruff_rc=0; pytest_rc=0; \
	echo "ruff check ."; \
	"$(VENV)/bin/ruff" check . || ruff_rc=$$?; \
	"$(VENV)/bin/python" -m pytest test -q $(PYTEST_ARGS) || pytest_rc=$$?; \
	if [ $$pytest_rc -ne 0 ]; then exit $$pytest_rc; fi; \
	if [ $$ruff_rc -ne 0 ]; then echo "ruff check failed"; exit $$ruff_rc; fi

bench: setup
	cd "$(ROOT)" && "$(VENV)/bin/human-limits-bench" $(BENCH_ARGS)

# N clients and a fuzzer against a node of its own, loopback only, stopping by itself (docs/reliability.md).
stress: setup
	cd "$(ROOT)" && ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "$(VENV)/bin/python" -m human_limits_ros.stress $(STRESS_ARGS)

clean:
	rm -rf "$(ROOT)/build" "$(ROOT)/.venv"
