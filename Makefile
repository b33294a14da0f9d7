# Two commands do everything on a fresh machine with Python >= 3.11 and pip:
#   make demo   synthesise a small UAVDT-layout dataset, scan it, report, export, diff
#   make test   the whole test suite (installs Debian's Chromium for the browser tests if needed)
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= demo-output

.PHONY: demo test install browser

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test,onnx]"
	# TrackEval (HOTA reference for the tests) pins the GUI build of OpenCV; we use the
	# headless one, so take TrackEval alone.
	$(BIN)/python -m pip install -q --no-deps "trackeval==1.3.0"
	# Compile the tracker's kernels once (numba caches them beside the source).
	$(BIN)/python -m sftrack.compiled
	touch $(STAMP)

install: $(STAMP)

browser:
	bash tools/install_chromium.sh

demo: $(STAMP)
	$(BIN)/uavdt-refine demo $(DEMO_OUT)

test: $(STAMP) browser
	$(BIN)/python -m pytest
