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

.PHONY: install demo test lint clean benchmark-eval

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

# The grasp benchmark (docs/evaluation.md): its bank, then the eleven methods and the oracle on the test seeds.
BENCH   ?= build
METHODS := full,no_pointing,no_transfer,no_rotation,paper_rotation,no_grasp_gesture,no_generator,robo_abc,robo_abc_object,ram,random_point,oracle
MEMBANK := $(VENV)/bin/membank

benchmark-eval: $(STAMP)
	$(MEMBANK) synth hoi4d $(BENCH)/bench-clips --clips 560 --seed 1000 --size 640x360 -j 2
	$(MEMBANK) ingest hoi4d $(BENCH)/bench-clips --out $(BENCH)/bench-bank -j 2 || test $$? -eq 1
	$(MEMBANK) synth label-parts $(BENCH)/bench-bank --clips $(BENCH)/bench-clips
	$(MEMBANK) embed $(BENCH)/bench-bank
	$(MEMBANK) eval --bank $(BENCH)/bench-bank --out $(BENCH)/bench-eval --split test --scenes clutter \
	  --episodes 28 --methods $(METHODS) -j 2

lint: $(STAMP)
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) $(DEMO)
