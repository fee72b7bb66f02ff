# hairlab: `make demo` and `make test` do everything on a fresh Debian machine with Python 3.11.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# the demo's capture; DEMO_SIZE=1920x1080 renders it at the paper's resolution (slower)
DEMO_SIZE   ?= 960x540
DEMO_FRAMES ?= 60

# Debian packages the tests need: a virtual display and Mesa for napari/pyvista, Qt's X libraries
DEBS := xvfb xauth libgl1 libegl1 libgl1-mesa-dri libglx-mesa0 libxkbcommon-x11-0 libxcb-icccm4 \
        libxcb-image0 libxcb-keysyms1 libxcb-randr0 libxcb-render-util0 libxcb-xinerama0 libxcb-xfixes0 \
        libxcb-shape0 libxcb-cursor0 libdbus-1-3 libfontconfig1

.PHONY: setup demo test lint debs benchmark bench-triangulate clean

$(STAMP): pyproject.toml napari_plugin/pyproject.toml
	@$(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || { $(SUDO) apt-get update && $(SUDO) apt-get install -y python3-venv; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]' -e './napari_plugin[pyqt6]'
	touch $(STAMP)

setup: $(STAMP)

debs:
	@missing=$$(for p in $(DEBS); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $$missing; \
	fi

demo: setup
	$(BIN)/hairlab synth demo --size $(DEMO_SIZE) --frames $(DEMO_FRAMES) --force
	$(BIN)/hairlab run demo/session
	@echo "--- error against the ground truth (demo/truth) ---"
	$(BIN)/hairlab evaluate demo/session demo/truth

test: setup debs
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

lint: setup
	$(BIN)/ruff check .

benchmark: setup
	$(BIN)/python benchmarks/pipeline_stages.py

# aniposelib lives in its own venv: its OpenCV wheel would replace the headless one
.bench-venv/.installed:
	$(PYTHON) -m venv .bench-venv
	.bench-venv/bin/python -m pip install --quiet aniposelib
	touch $@

bench-triangulate: setup .bench-venv/.installed
	$(BIN)/python benchmarks/triangulate.py --aniposelib-python .bench-venv/bin/python

clean:
	rm -rf $(VENV) .bench-venv demo .pytest_cache
