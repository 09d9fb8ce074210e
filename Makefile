# kinect_mocap: every target depends on `setup`, so a fresh clone needs nothing but `make demo` / `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
# Blender's extension tool, from whichever bpy the venv holds (bpy/<major.minor>/...).
BLENDER_EXT = $(firstword $(wildcard $(VENV)/lib/python3.11/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/blender_ext.py))
# The other Blender lines `make test` covers, each in its own venv (requirements-<line>.txt, constraints-<line>.txt):
# the Blender-facing tests (`pytest -m blender`) on 4.2 LTS and 4.5 LTS; the rest (pure layers) on numpy 2 without bpy.
BPY_LINES := bpy42 bpy45
EXTRA_VENVS := $(addprefix .venv-,$(BPY_LINES) numpy2)
# Blender 5.3's extension code (bl_pkg of the bpy 5.3.1 wheel, Python 3.13), for its compatibility checks.
BL_PKG_53 := .bl_pkg-5.3.1
DEBIAN_PACKAGES := libopenni2-0 libopenni2-dev
PYTEST_ARGS ?=

.PHONY: setup test test-main demo addon wheels bench validate native clean debian

setup: $(STAMP) $(addsuffix /.setup-stamp,$(EXTRA_VENVS)) $(BL_PKG_53)/.stamp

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

# Extra venvs: pip's cache is not used (nothing kept outside the repo); everything lives in .venv-<line>/.
.venv-%/.setup-stamp: requirements-%.txt constraints-%.txt pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "setup: $(PYTHON) not found"; exit 1; }
	test -x .venv-$*/bin/python || $(PYTHON) -m venv .venv-$*
	.venv-$*/bin/python -m pip install -q --no-cache-dir -c constraints-$*.txt -r requirements-$*.txt
	.venv-$*/bin/python -m pip install -q --no-cache-dir --no-deps -e .
	.venv-$*/bin/python tools/check_venv.py $*
	touch $@

$(BL_PKG_53)/.stamp: $(STAMP)
	rm -rf $(BL_PKG_53) && mkdir -p $(BL_PKG_53)/download
	$(PY) -m pip download -q --no-cache-dir --no-deps --only-binary=:all: --python-version 3.13 \
	  --platform manylinux_2_28_x86_64 -d $(BL_PKG_53)/download bpy==5.3.1
	$(PY) tools/check_venv.py extract-bl-pkg $(BL_PKG_53)/download/bpy-5.3.1-*.whl $(BL_PKG_53)
	rm -rf $(BL_PKG_53)/download
	touch $@

# The whole suite on bpy 5.0.1, then the Blender-facing tests on 4.2 LTS and 4.5 LTS, then the pure layers on
# numpy 2 (no bpy). Every run is attempted; the target fails if any failed.
test: setup
	@status=0; \
	echo "== bpy 5.0.1: whole suite"; $(PY) -m pytest -q $(PYTEST_ARGS) || status=1; \
	for line in $(BPY_LINES); do \
	  echo "== $$line: Blender-facing tests"; .venv-$$line/bin/python -m pytest -q -m blender $(PYTEST_ARGS) || status=1; \
	done; \
	echo "== numpy 2, no bpy: everything else"; .venv-numpy2/bin/python -m pytest -q -m "not blender" $(PYTEST_ARGS) || status=1; \
	exit $$status

test-main: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

# demo, addon, bench, validate and native need only the main venv (the extra lines are for `make test`).
demo: $(STAMP) addon
	$(PY) -m kinect_mocap.demo --out out

# The wheels the extension bundles: addon/extension_wheels.txt, one pin a line, for every platform and Python.
wheels: $(STAMP)
	$(PY) tools/extension_wheels.py

# One zip per platform (linux-x64, windows-x64, macos-arm64, macos-x64), each validated by Blender's own tool.
addon: wheels
	mkdir -p dist
	rm -f dist/kinect_mocap-*.zip
	$(PY) $(BLENDER_EXT) build --split-platforms --source-dir addon/kinect_mocap --output-dir dist
	for z in dist/kinect_mocap-*.zip; do $(PY) $(BLENDER_EXT) validate "$$z" || exit 1; done
	@ls -l dist/kinect_mocap-*.zip

bench: $(STAMP)
	$(PY) -m bench --out out/bench

validate: $(STAMP)
	$(PY) -m kinect_mocap.validation --out out/validate

# The open tracker on rendered people (rendered frames cached in out/validate_tracker/frames/).
.PHONY: validate-tracker
validate-tracker: $(STAMP)
	$(PY) -m kinect_mocap.validation.tracker_validation --out out/validate_tracker

native: $(STAMP)
	cmake -S native -B native/build -DCMAKE_BUILD_TYPE=Release
	cmake --build native/build -j2

clean:
	rm -rf out dist build native/build $(EXTRA_VENVS) $(BL_PKG_53)
