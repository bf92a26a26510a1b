# ProbeMDE: two commands for a fresh machine (Python 3.11, pip, gcc).
#   make demo   set up .venv and run the main job
#   make test   set up .venv and run the test suite
#   make venv   only set up .venv (re-running is instant when nothing changed)
#   make ros_ws build the colcon workspace (for `ros2 run` / `ros2 launch` users)

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.probemde-installed
DEMO_OUT ?= out/demo

.PHONY: venv demo test ros_ws clean

venv: $(STAMP)

$(STAMP): requirements.txt src/probemde_core/setup.py src/probemde_nodes/setup.py
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --config-settings editable_mode=compat \
		-e src/probemde_core -e src/probemde_nodes
	$(BIN)/python -m probemde_core.sim.precompile
	@touch $(STAMP)

# the demo's ROS graph stays on this host unless you say otherwise
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

demo: venv
	rm -rf $(DEMO_OUT)
	$(BIN)/probemde session --precision portable --out $(DEMO_OUT)
	@echo "main job done: see $(DEMO_OUT)/fig4.png, $(DEMO_OUT)/session.json and the bag $(DEMO_OUT)/bag"

test: venv
	$(BIN)/python -m pytest

ros_ws: venv
	cd ros_ws && ../$(BIN)/colcon build --symlink-install

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log out
