# One-command setup, demo, tests and benchmarks. Everything lives in .venv (Python 3.11).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PACKAGES := highway_common highway_ros sim_node planner_node controller_node highway_gym decision_node bringup
PACKAGE_FILES := $(foreach p,$(PACKAGES),$(p)/setup.py $(p)/package.xml)

.PHONY: setup sb3-venv xvfb demo test test-core lint colcon bench reproduce reproduce-paper generalize clean

## setup: create .venv and install the pinned dependencies and the eight packages (idempotent)
setup: $(STAMP)

$(STAMP): requirements.txt requirements-runtime.txt $(PACKAGE_FILES)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt 2>&1 | grep -v 'is ignored' || true
	$(PY) -c 'import torch, rclpy, osqp, numba, gymnasium'
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --config-settings editable_mode=compat $(foreach p,$(PACKAGES),-e ./$(p))
	touch $(STAMP)

## sb3-venv: the bench's own venv of bench/sb3_dqn.py (.venv-sb3, git-ignored): the pinned
## Stable-Baselines3 and torch of bench/requirements-sb3.txt, and the project's sources on its
## path through a .pth file (nothing is installed into .venv or from the packages)
SB3_VENV ?= .venv-sb3
SB3_PACKAGES := highway_common sim_node planner_node controller_node highway_gym decision_node

sb3-venv: $(SB3_VENV)/.installed

$(SB3_VENV)/.installed: bench/requirements-sb3.txt
	test -x $(SB3_VENV)/bin/python || $(PYTHON) -m venv $(SB3_VENV)
	$(SB3_VENV)/bin/python -m pip install -q --disable-pip-version-check -r bench/requirements-sb3.txt 2>&1 | grep -v 'is ignored' || true
	$(SB3_VENV)/bin/python -c 'import stable_baselines3, torch, numba, osqp, gymnasium'
	printf '$(CURDIR)/%s\n' $(SB3_PACKAGES) > "$$($(SB3_VENV)/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')/highway_project.pth"
	$(SB3_VENV)/bin/python -c 'import highway_gym, decision_node.evaluation'
	touch $@

## demo: the main job: the four-node ROS 2 graph drives 3 oncoming episodes with the shipped
## policy, prints the summary, writes a filmstrip PNG and records the run to an MCAP bag
demo: setup
	$(VENV)/bin/highway-run --scenario oncoming --episodes 3 --out out/demo

## xvfb: the X server of the window test; as root on Debian (CI) installed when Xvfb is missing
xvfb:
	@if ! command -v Xvfb >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && apt-get install -y -qq xvfb; \
	  else echo 'Xvfb is missing (Debian: apt-get install xvfb): the window test skips'; fi; fi

## test: the whole test suite (the command CI runs)
test: setup xvfb
	$(PY) -m pytest

## test-core: the core tests alone: no rclpy, no node, no graph, nothing slow (about a minute)
test-core: setup
	$(PY) -m pytest -m "not dds and not slow"

## lint: ruff (ROS Python style: 99 columns, single quotes, PEP 257)
lint: setup
	$(VENV)/bin/ruff check .

## colcon: build the ROS 2 workspace ros2_ws with the venv's colcon
colcon: setup
	cd ros2_ws && PATH=$(CURDIR)/$(VENV)/bin:$$PATH colcon build --event-handlers console_direct-

## bench: simulator and training throughput benchmarks (figures go to docs/benchmarks.md)
bench: setup
	$(PY) bench/sim_throughput.py
	$(PY) bench/train_throughput.py
	$(PY) bench/graph.py

## reproduce: train 3 observations x 2 scenarios x 3 seeds, then docs/results.md and policies
reproduce: setup
	$(VENV)/bin/highway-reproduce run
	$(VENV)/bin/highway-reproduce report

## reproduce-paper: the same 18 runs with the paper as printed (preset paper_strict: Table II
## and the paper's text) into runs/reproduce-paper, then its section of docs/results.md
reproduce-paper: setup
	$(VENV)/bin/highway-reproduce run --target paper
	$(VENV)/bin/highway-reproduce report --target paper

## generalize: the generalisation benchmark on the mixed scenario (N = 1, 10, 100, unlimited
## training configurations x 3 seeds x 3 observations, the shield-trained and the shield-taught
## generalists), tested on held-out configurations: docs/generalization.md, the shipped mixed-*
## (and mixed-*-distilled: the shield distilled into a safety head of the plain generalists)
generalize: setup
	$(VENV)/bin/highway-generalize run --taught 1000
	$(VENV)/bin/highway-generalize run --configs --shield --observations full \
		--hidden-units 128 --buffer-size 1000000 --total-steps 12000000 --eval-every 400000 \
		--car-encoder 64 --time-features
	$(VENV)/bin/highway-generalize run --configs --shield --observations limited \
		--hidden-units 128 --buffer-size 1000000 --total-steps 12000000 --eval-every 400000
	$(VENV)/bin/highway-generalize run --configs --shield --observations grid \
		--hidden-units 128 --buffer-size 1000000 --grid-steps 4000000 --eval-every 400000
	$(VENV)/bin/highway-generalize select --modes shield
	$(VENV)/bin/highway-generalize report --ship --variant-episodes 500
	$(VENV)/bin/highway-distil generalists --ship --observations full limited
	$(VENV)/bin/highway-train --preset mixed --observation grid --hidden-units 128 \
		--buffer-size 1000000 --total-steps 2000000 --eval-every 200000 --seed 1 --no-progress \
		--out-dir runs/distil-strong/grid-base-s1
	$(VENV)/bin/highway-distil generalists --ship --observations grid --runs runs/distil-strong \
		--base grid=runs/distil-strong/grid-base-s1/best.safetensors \
		--threshold-candidates 0.7 0.75 0.8 --threshold-max-collision-pct 0.9 \
		--threshold-episodes 4000 --threshold-first-episode 2000

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log out
