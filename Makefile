# Two commands set up a fresh machine: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed
DEMO   ?= demo-out

export RAY_USAGE_STATS_ENABLED = 0
export HF_HUB_OFFLINE = 1
export PYTHONDONTWRITEBYTECODE = 1

.PHONY: install demo test lint clean

install: $(STAMP)

# torch is pinned in the same install as everything else (requirements.txt) so pip never picks a CUDA
# build; mediapipe 0.10.14 goes in alone with --no-deps (its declared deps clobber opencv-headless).
$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q -r requirements.txt
	$(PIP) install -q --no-deps mediapipe==0.10.14
	$(PIP) install -q --no-deps -e .
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m pipeline.demo --out $(DEMO)

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) $(DEMO)
