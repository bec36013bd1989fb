# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create (or reuse) .venv, install the project into it, and install the Debian packages for
# offscreen rendering (EGL + Mesa) when they are missing.

export MUJOCO_GL ?= egl
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml constraints/py311.txt | sha1sum | cut -c1-12)
GL_PACKAGES := libegl1 libgl1-mesa-dri
# the VR page's browser test (Playwright drives Debian's chromium)
BROWSER_PACKAGES := chromium
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup system-deps browser-deps demo test test-py312 bench clean

TF2_MSGS := ros_ws/src/tf2_msgs
TF2_STAMP := $(VENV)/.tf2_msgs-$(shell cat $(TF2_MSGS)/CMakeLists.txt $(TF2_MSGS)/package.xml $(TF2_MSGS)/msg/*.msg | sha1sum | cut -c1-12)

setup: system-deps $(STAMP) $(TF2_STAMP)

$(STAMP): pyproject.toml constraints/py311.txt
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints/py311.txt -e '.[learning,interchange,test,interfaces]'
	@rm -f $(VENV)/.installed-* && touch $@

# tf2_msgs (TFMessage) built from ros_ws into an environment ($(1)), beside the ROS wheels' own packages
define build_tf2_msgs
	@echo "building $(TF2_MSGS) into $(1) (log: build/tf2_msgs-$(notdir $(1)).log)"
	@rm -rf build/tf2_msgs-$(notdir $(1)) && mkdir -p build
	@PATH="$(abspath $(1))/bin:$$PATH" cmake -S $(TF2_MSGS) -B build/tf2_msgs-$(notdir $(1)) -Wno-dev \
		-DBUILD_TESTING=OFF -DCMAKE_INSTALL_PREFIX="$(abspath $(1))" -DCMAKE_PREFIX_PATH="$(abspath $(1))" \
		-DPython3_EXECUTABLE="$(abspath $(1))/bin/python" > build/tf2_msgs-$(notdir $(1)).log 2>&1 \
		&& PATH="$(abspath $(1))/bin:$$PATH" cmake --build build/tf2_msgs-$(notdir $(1)) -j 2 \
			>> build/tf2_msgs-$(notdir $(1)).log 2>&1 \
		&& cmake --install build/tf2_msgs-$(notdir $(1)) >> build/tf2_msgs-$(notdir $(1)).log 2>&1 \
		|| { tail -30 build/tf2_msgs-$(notdir $(1)).log; exit 1; }
	@$(1)/bin/python -c "from tf2_msgs.msg import TFMessage"
endef

$(TF2_STAMP): $(STAMP)
	$(call build_tf2_msgs,$(VENV))
	@rm -f $(VENV)/.tf2_msgs-* && touch $@

# Python 3.12 with NumPy 1.26 (a stock Jazzy's), without torch: the ROS graph's tests
PYTHON312 ?= $(shell for p in python3.12 $(HOME)/.pyenv/versions/3.12*/bin/python; do \
	$$p -c 'import sys; assert sys.version_info[:2] == (3, 12); print(sys.executable)' 2>/dev/null && break; done)
VENV312 ?= .venv312
STAMP312 := $(VENV312)/.installed-$(shell cat pyproject.toml constraints/py312-jazzy.txt $(TF2_MSGS)/CMakeLists.txt | sha1sum | cut -c1-12)
ROS_GRAPH_TESTS := tests/test_ros_graph.py tests/test_ros_ws.py tests/test_bad_input.py tests/test_frames.py \
	tests/test_bags.py tests/test_split.py tests/test_vr.py tests/test_vr_browser.py

$(STAMP312): pyproject.toml constraints/py312-jazzy.txt
	@[ -n "$(PYTHON312)" ] || { echo "make test-py312: no Python 3.12 found (python3.12 or pyenv's)"; exit 1; }
	@[ -x $(VENV312)/bin/python ] || $(PYTHON312) -m venv $(VENV312)
	$(VENV312)/bin/python -m pip install -q --upgrade pip
	$(VENV312)/bin/python -m pip install -q -c constraints/py312-jazzy.txt -e '.[test,interfaces]'
	$(call build_tf2_msgs,$(VENV312))
	@rm -f $(VENV312)/.installed-* && touch $@

test-py312: system-deps browser-deps $(STAMP312)
	$(VENV312)/bin/python -m pytest -q $(ROS_GRAPH_TESTS)

# Debian packages $(1) (for $(2)) that are not installed yet
define apt_install
	@missing=$$(for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing $$missing for $(2)"; \
		$(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q $$missing; \
	fi
endef

system-deps:
	$(call apt_install,$(GL_PACKAGES),offscreen rendering)

browser-deps:
	$(call apt_install,$(BROWSER_PACKAGES),the VR page's browser test)

demo: setup
	$(VENV)/bin/vital demo --out runs/demo

test: setup browser-deps
	$(PY) -m pytest -q

bench: setup
	$(VENV)/bin/vital bench sim --task usb_plug --json
	$(VENV)/bin/vital bench operators --episodes 50 --json
	$(VENV)/bin/vital bench graph

clean:
	rm -rf runs build *.egg-info .pytest_cache
