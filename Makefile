# kinect_mocap: every target depends on `setup`, so a fresh clone needs nothing but `make demo` / `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
DEBIAN_PACKAGES := libopenni2-0 libopenni2-dev
PYTEST_ARGS ?=

.PHONY: setup test demo addon bench validate native clean debian

setup: $(STAMP)

$(STAMP): requirements.txt constraints.txt pyproject.toml
	@$(MAKE) --no-print-directory debian
	@command -v $(PYTHON) >/dev/null || { echo "setup: $(PYTHON) not found (bpy 5.0.1 needs CPython 3.11)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c constraints.txt -r requirements.txt
	$(PY) -m pip install -q -c constraints.txt --no-deps -e .
	$(PY) -c "import bpy, numpy, scipy; assert numpy.__version__.startswith('1.'), numpy.__version__"
	touch $(STAMP)

# Debian packages the native helper and the OpenNI2 tests use; installed only when missing.
debian:
	@missing=""; for p in $(DEBIAN_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "setup: installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS)

demo: setup addon
	$(PY) -m kinect_mocap.demo --out out

SCIPY_WHEEL := addon/kinect_mocap/wheels/scipy-1.16.3-cp311-cp311-manylinux2014_x86_64.manylinux_2_17_x86_64.whl

$(SCIPY_WHEEL):
	$(PY) -m pip download -q --no-deps --only-binary=:all: --python-version 3.11 \
	  --platform manylinux2014_x86_64 -d addon/kinect_mocap/wheels scipy==1.16.3

addon: setup $(SCIPY_WHEEL)
	mkdir -p dist
	rm -f dist/kinect_mocap-*.zip
	$(PY) $(BLENDER_EXT) build --source-dir addon/kinect_mocap --output-dir dist
	$(PY) $(BLENDER_EXT) validate dist/kinect_mocap-*.zip

bench: setup
	$(PY) -m bench --out out/bench

validate: setup
	$(PY) -m kinect_mocap.validation --out out/validate

# The open tracker on rendered people (rendered frames cached in out/validate_tracker/frames/).
.PHONY: validate-tracker
validate-tracker: setup
	$(PY) -m kinect_mocap.validation.tracker_validation --out out/validate_tracker

native: setup
	cmake -S native -B native/build -DCMAKE_BUILD_TYPE=Release
	cmake --build native/build -j2

clean:
	rm -rf out dist build native/build
