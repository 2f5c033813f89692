# scenesem: `make demo` and `make test` are all a new machine needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
SCENESEM := $(VENV)/bin/scenesem
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out
FRAMES ?= 1-24
SPP    ?= 16

.PHONY: all venv demo test test-wheel lint bench bench-peers corpus soak batch schema example clean

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,plot,dist,coco,denoise,jit]'
	touch $(STAMP)

venv: $(STAMP)

DEMO_RES ?= 960x540

# the main job on the bundled scene: encode, render, decode and a contact sheet in $(OUT)/
demo: venv
	$(SCENESEM) run data/table.usda -o $(OUT) --frames 1-120x30 --spp $(SPP) --bits 16 --resolution $(DEMO_RES) --resume
	@echo "demo outputs in $(OUT)/: table.encoded.usda renders/ semantics/ table.sheet.png run.json"

test: venv test-wheel
	$(PY) -m pytest -q -n 2 -p no:cacheprovider

# the wheel installs into a fresh venv and runs encode -> render -> decode from outside the checkout
# (about 25 s with a warm pip cache; redone only when the package or pyproject.toml change)
WHEEL_STAMP := $(VENV)/.wheel-stamp
PACKAGE_FILES := $(shell find semantics_cli -type f \( -name '*.py' -o -name '*.json' -o -name '*.usda' \) 2>/dev/null)
$(WHEEL_STAMP): pyproject.toml $(PACKAGE_FILES) data/table.usda .ci/wheel-check | venv
	.ci/wheel-check $(PY)
	touch $(WHEEL_STAMP)

test-wheel: $(WHEEL_STAMP)

lint: venv
	$(VENV)/bin/ruff check semantics_cli tests

bench: venv
	$(SCENESEM) bench --out bench-out

# the same frame rendered by Mitsuba 3 and Blender Cycles beside scenesem (bpy's download: opt-in). mitsuba is in
# the venv already (the dev extra; its llvm_ad_rgb variant is compared too when an LLVM >= 19 library is found:
# Debian apt-get install libllvm19); bpy (Python 3.11 only, pins numpy < 2) into its own $(BPY_VENV), run as a child process
BPY_VENV := .venv-bpy
bench-peers: venv
	test -x $(BPY_VENV)/bin/python || $(PYTHON) -m venv $(BPY_VENV)
	$(BPY_VENV)/bin/python -m pip install --quiet 'bpy==5.0.1' || echo "bpy not installable here: Cycles left out"
	SCENESEM_BPY_PYTHON=$(abspath $(BPY_VENV))/bin/python $(SCENESEM) bench --out bench-out/peers-run --section peers --section subdivision-peer --peers --reference-cache bench-out/peer-references

corpus: venv
	$(SCENESEM) corpus ../shared/corpus/usd --out $(OUT)/corpus

# the 1,000-frame soak (tests/test_soak.py; make test runs it on 40 frames): a semantics-only run with a worker
# and then the client SIGKILLed and the output disk (a tmpfs: needs root) full for one frame, resumed to outputs
# byte-identical to an undisturbed run's
SOAK_FRAMES ?= 1000
soak: venv
	SCENESEM_SOAK_FRAMES=$(SOAK_FRAMES) $(PY) -m pytest tests/test_soak.py -q -s -p no:cacheprovider

# one chunk of a CI batch run: make batch FRAMES=1-24 (re-running resumes)
batch: venv
	$(SCENESEM) run data/table.usda -o $(OUT)/batch --frames $(FRAMES) --spp $(SPP) --bits 16 --resolution $(DEMO_RES) --resume

schema: venv
	$(PY) -m semantics_cli.usd.genschema

example: venv
	$(SCENESEM) example table -o data/table.usda

clean:
	rm -rf $(OUT) bench-out .pytest_cache
