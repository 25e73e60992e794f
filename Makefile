# torchsph: the two commands a newcomer needs are `make demo` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench clean

# Set-up: a virtualenv with the CPU build of torch 2.13.0, ninja (so torch-cluster compiles
# on all cores) and torch-cluster built from source against that torch; the editable install of
# this package compiles its C++ pair passes (setup.py, csrc/: ~30 s; without a compiler it
# installs without them and runs the pure-PyTorch path).
$(STAMP): pyproject.toml setup.py $(wildcard csrc/*.cpp csrc/*.h)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install ninja wheel setuptools
	$(BIN)/python -c "import torch_cluster" 2>/dev/null || MAX_JOBS=$$(nproc) $(BIN)/pip install --no-build-isolation torch-cluster
	$(BIN)/pip install --no-build-isolation -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# The main job on its embedded default (about 8 minutes on 2 CPU cores): solve a paper scene with
# the paper's method -> generate the smoke alpha-sweep -> train the smoke surrogate -> evaluate it
# and the shipped pretrained surrogate against fresh solver rollouts and baselines -> runs/demo/report.md.
demo: $(STAMP)
	$(BIN)/surrogate pipeline --out runs/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

# Quick benchmarks (a few minutes on 2 cores); the paper's tables: benchmarks/paper/table{2,3,4}_*.py
bench: $(STAMP)
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python benchmarks/speed/neighbors.py --repeats 3 --json runs/bench/neighbors.json
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python benchmarks/speed/dam_break_vs_splishsplash.py --json runs/bench/dam_break.json
	$(BIN)/python benchmarks/paper/plot_fig4.py --out runs/bench/fig4.png

clean:
	rm -rf runs .pytest_cache
