# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create (or reuse) .venv, install the project into it, and install the Debian packages for
# offscreen rendering (EGL + Mesa) when they are missing.

export MUJOCO_GL ?= egl
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)
GL_PACKAGES := libegl1 libgl1-mesa-dri
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup system-deps demo test bench clean

TF2_MSGS := ros_ws/src/tf2_msgs
TF2_STAMP := $(VENV)/.tf2_msgs-$(shell cat $(TF2_MSGS)/CMakeLists.txt $(TF2_MSGS)/package.xml $(TF2_MSGS)/msg/*.msg | sha1sum | cut -c1-12)

setup: system-deps $(STAMP) $(TF2_STAMP)

$(STAMP): pyproject.toml
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,interfaces]'
	@rm -f $(VENV)/.installed-* && touch $@

# tf2_msgs (TFMessage) built from ros_ws into the environment, beside the ROS wheels' own packages
$(TF2_STAMP): $(STAMP)
	@echo "building $(TF2_MSGS) into $(VENV) (log: build/tf2_msgs.log)"
	@rm -rf build/tf2_msgs && mkdir -p build
	@PATH="$(abspath $(VENV))/bin:$$PATH" cmake -S $(TF2_MSGS) -B build/tf2_msgs -Wno-dev -DBUILD_TESTING=OFF \
		-DCMAKE_INSTALL_PREFIX="$(abspath $(VENV))" -DCMAKE_PREFIX_PATH="$(abspath $(VENV))" \
		-DPython3_EXECUTABLE="$(abspath $(PY))" > build/tf2_msgs.log 2>&1 \
		&& PATH="$(abspath $(VENV))/bin:$$PATH" cmake --build build/tf2_msgs -j 2 >> build/tf2_msgs.log 2>&1 \
		&& cmake --install build/tf2_msgs >> build/tf2_msgs.log 2>&1 \
		|| { tail -30 build/tf2_msgs.log; exit 1; }
	@$(PY) -c "from tf2_msgs.msg import TFMessage"
	@rm -f $(VENV)/.tf2_msgs-* && touch $@

system-deps:
	@missing=$$(for p in $(GL_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing $$missing for offscreen rendering"; \
		$(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q $$missing; \
	fi

demo: setup
	$(VENV)/bin/vital demo --out runs/demo

test: setup
	$(PY) -m pytest -q

bench: setup
	$(VENV)/bin/vital bench sim --task usb_plug --json
	$(VENV)/bin/vital bench operators --episodes 50 --json
	$(VENV)/bin/vital bench graph

clean:
	rm -rf runs build *.egg-info .pytest_cache
