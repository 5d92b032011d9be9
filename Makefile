# fgslam: every target installs first, so `make demo` and `make test` work on a fresh machine.
VENV    ?= .venv
PY      := $(VENV)/bin/python
PIP     := $(PY) -m pip
STAMP   := $(VENV)/.installed
PYTHON  ?= $(shell command -v python3.11 || command -v python3)
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
EXTRAS  ?= dev,models,bench,batch,bags,viewer,video

.PHONY: install lint test test-slow demo bench clean

install: $(STAMP)

# torch is pinned to the CPU build before anything else can pull a CUDA build of several GB;
# torchvision only for RAFT's Python model code, --no-deps so it cannot replace that torch (its
# compiled ops do not load beside it: fgslam/flow/torchvision_raft.py explains the import shim).
$(STAMP): pyproject.toml Makefile
	@ldconfig -p | grep -q 'libusb-1.0.so.0' || { $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq libusb-1.0-0; }
	@test -x /usr/bin/chromium || { $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq chromium; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q --no-deps torchvision==0.28.0
	$(PIP) install -q -e '.[$(EXTRAS)]'
	@touch $(STAMP)

lint: install
	$(VENV)/bin/ruff check .

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m slow

demo: install
	$(VENV)/bin/fgslam demo

bench: install
	$(PY) -m bench.dense_flow_factor
	$(PY) -m bench.rasterizer

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
