# Two commands do all the set-up on a fresh machine:
#   make demo   train TimewarpVAE and beta-VAE on the LASA handwriting data, write report/index.html
#   make test   run the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.demospace-installed
# extra pip arguments for the torch install, e.g. on a machine without a local CPU wheel:
#   make test TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"
TORCH_PIP_ARGS ?=

.PHONY: demo test lint clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# the CPU build of torch first, so nothing below resolves a multi-GB CUDA build
	$(PY) -m pip install --quiet torch==2.13.0 $(TORCH_PIP_ARGS)
	# constraints.txt: the versions the published figures were made with (MuJoCo)
	$(PY) -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	rm -rf runs/demo_lasa_timewarpvae runs/demo_lasa_betavae report
	$(VENV)/bin/demospace train configs/demo_lasa_timewarpvae.yaml --out runs/demo_lasa_timewarpvae
	$(VENV)/bin/demospace train configs/demo_lasa_betavae.yaml --out runs/demo_lasa_betavae
	$(VENV)/bin/demospace report runs/demo_lasa_timewarpvae runs/demo_lasa_betavae --out report
	@echo "open report/index.html"

test: $(STAMP)
	sh scripts/install_browser.sh   # Debian chromium + chromedriver for the explorer's browser test
	sh scripts/install_render.sh    # EGL + Mesa for MuJoCo offscreen rendering (yarn task camera, GIFs)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

clean:
	rm -rf runs report .pytest_cache
