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

setup: system-deps $(STAMP)

$(STAMP): pyproject.toml
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@rm -f $(VENV)/.installed-* && touch $@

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
