# Two commands for a fresh machine: `make demo` and `make test`. Both create or update .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TORCH_PINS ?= torch==2.14.1 torchvision==0.29.1
DEMO_DIR ?= data/demo
FRESH_DIR ?= data/demo-fresh-humps015

.PHONY: demo test test-fast bench clean-demo

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH_PINS)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m charm3r.eval.compile
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/charm3r generate --out $(DEMO_DIR) --train-scenes 140 --val-scenes 10 \
		--train-heights 0 --val-heights all --workers 2 --seed 0
	mkdir -p runs/demo
	for h in -27 0 30; do $(BIN)/charm3r show $(DEMO_DIR) --split val --height $$h --index 0 \
		--out runs/demo/show_val0_h$$h.png; done
	$(BIN)/charm3r sweep configs/studies/demo.yaml --out runs/demo
	# the humps study's shipped models (models/) on fresh validation scenes with its humps, all 11 heights
	$(BIN)/charm3r generate --out $(FRESH_DIR) --train-scenes 0 --val-scenes 20 --val-heights all \
		--terrain 0.15 --terrain-wavelength 20,40 --workers 2 --seed 11
	$(BIN)/charm3r heights source=models/source-humps015-s0.pt charm3r=models/charm3r-humps015-s0.pt \
		--data $(FRESH_DIR) --out runs/demo/shipped

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

clean-demo:
	rm -rf $(DEMO_DIR) $(FRESH_DIR) runs/demo

bench: $(STAMP)
	$(BIN)/python benchmarks/render.py
	$(BIN)/python benchmarks/eval.py
