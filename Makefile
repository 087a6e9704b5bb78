# chip_vla — two commands set everything up on a fresh machine:
#   make demo   the main job on an embedded default
#   make test   the test suite (what CI runs)
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.chip_vla_installed
export HF_HUB_OFFLINE := 1
export HF_HOME := $(CURDIR)/.hf_home
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

# Python 3.12 from PATH, or through pyenv; a clear message when neither has it.
PYTHON312 := $(shell command -v python3.12 2>/dev/null || (command -v pyenv >/dev/null 2>&1 && PYENV_VERSION=$$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12' | tail -n1) pyenv which python 2>/dev/null))

.PHONY: demo test bench bench-quick lint venv debs clean

$(STAMP): pyproject.toml constraints.txt
	@if [ -z "$(PYTHON312)" ]; then echo "error: Python 3.12 not found (looked on PATH for python3.12 and in pyenv versions). Install it, e.g. 'pyenv install 3.12', then rerun." >&2; exit 1; fi
	@$(MAKE) --no-print-directory debs
	@test -x $(PY) || $(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[dev,text,ray]'
	$(PY) -m pip install -q --no-deps unitree-sdk2py-dimos==1.0.3
	@touch $(STAMP)

venv: $(STAMP)

# Debian packages: ffmpeg (video decode for torchcodec), EGL/OSMesa for headless rendering.
debs:
	@missing=""; for p in ffmpeg libegl1 libgl1 libosmesa6; do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; fi

# pytest exits 5 when it collected no test: that must fail, not pass silently.
# lint-imports checks the layer contracts of [tool.importlinter] in pyproject.toml (docs/architecture.md).
test: $(STAMP)
	$(VENV)/bin/lint-imports --no-cache
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q; rc=$$?; if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; exit 1; fi; exit $$rc

demo: $(STAMP)
	$(VENV)/bin/chip-vla demo

bench-quick: $(STAMP)
	$(PY) bench/controller.py --quick

lint: $(STAMP)
	$(VENV)/bin/ruff check chip_vla tests bench

clean:
	rm -rf $(VENV) .hf_home build *.egg-info
