# firebim — the two commands a newcomer needs: `make demo` and `make test`.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.firebim-setup
STAMP_RUN := $(VENV)/.firebim-setup-run
GEN := services/v1
PROTOS := $(wildcard proto/firebim/v1/*.proto)
PROTO_STAMP := $(GEN)/.stamp

.PHONY: setup setup-run proto test test-fast test-tier2 test-all test-hosts demo bench bench-queue bench-queue-pg bench-tls eval lint model model-bg faces faces-v5 faces-v6 faces-v7 train-setup verifier eval-real clean help

help:
	@echo "make demo   - set up if needed, synthesise the demo scene, run it through the local stack, print results"
	@echo "make test   - set up if needed, run the test suite (under 15 min)"
	@echo "make test-fast - the first tier: units and in-process pipelines, no bus, no SfM, no wheel build (under 2 min)"
	@echo "make test-tier2 - the second tier: services on a bus, SfM, the wheel, real IFC models (make test runs both)"
	@echo "make test-hosts - a survey across three hosts (network namespaces, root), every service on its own identity"
	@echo "make bench  - stage benchmarks (ratios against baselines measured in the same run)"
	@echo "make bench-queue - the task queue's lease and enqueue rates from 2,000 to 200,000 tasks queued"
	@echo "make bench-queue-pg - the same with the queue on PostgreSQL (a throw-away server)"
	@echo "make bench-tls - mutual TLS + access rules vs plain TCP on the bus (4 MB blob puts, small requests)"
	@echo "make eval   - case-one and case-two against the paper's Tables 5 and 6"
	@echo "make lint   - proto lint, byte-compile, pyflakes, the layers (import-linter)"
	@echo "make proto  - regenerate protobuf code into $(GEN) (firebim.v1)"
	@echo "make model  - continue the bundled model's training campaign for HOURS (default 10; optional deps)"
	@echo "make model-bg - the same in the background, niced (tools/train/ctl.sh status|pause|resume|stop)"
	@echo "make faces-v5 - render the v5-clutter training faces (resumable, lowest priority) and mix in the real photos"
	@echo "make faces-v6 - v5 plus 8 scenes of household things in the assets' colours (the campaign's data since session 19)"
	@echo "make faces-v7 - v6 with plain white ceilings lit as real ones are (session 21; validation stays v5's)"
	@echo "make verifier - train and calibrate the second-stage verifier (build/verifier; ~1 h CPU)"
	@echo "make eval-real - the bundled model on real photos in ../shared/data (as photographed, survey scale)"
	@echo "make eval-faces - the bundled model's mask AP50 on v7's validation faces by instance size, and what it misses (needs make faces-v7; make faces-v7val adds the same scenes in v7's look)"
	@echo "make bench-sfm-workers - SfM with one and two reconstruct workers (one thread each) beside the one-task path"
	@echo "make eval-align - the automatic alignment on walks rendered in the real models of ../shared/data (SfM: ~1 h)"

# setup: everything the tests need; setup-run: only what running firebim needs (make demo)
setup: $(STAMP) $(PROTO_STAMP)

setup-run: $(STAMP_RUN) $(PROTO_STAMP)

$(STAMP_RUN): requirements.txt pyproject.toml tools/setup.sh
	bash tools/setup.sh demo
	touch $@

$(STAMP): $(STAMP_RUN) requirements-dev.txt
	bash tools/setup.sh test
	touch $@

proto: $(PROTO_STAMP)

$(PROTO_STAMP): $(PROTOS) tools/gen_proto.py $(STAMP_RUN)
	$(BIN)/python tools/gen_proto.py
	touch $@

# two test processes (pytest-xdist; a file's tests stay together, sharing its fixtures): on 2 cores much of the
# suite waits on processes, the bus and I/O, so the run takes ~12 instead of ~15 minutes. Tests marked `serial`
# measure time against time (a throughput ratio) and run alone afterwards.
PARALLEL := -n 2 --dist loadfile

test: setup
	$(BIN)/python -m pytest -q -m "not slow and not serial" $(PARALLEL) tests
	$(BIN)/python -m pytest -q -m "not slow and serial" tests

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow and not bus and not heavy" tests

# the second tier: services on a bus, processes, SfM, the wheel, real IFC models (make test = both tiers)
test-tier2: setup
	$(BIN)/python -m pytest -q -m "not slow and not serial and (bus or heavy)" $(PARALLEL) tests
	$(BIN)/python -m pytest -q -m "not slow and serial and (bus or heavy)" tests

test-all: setup
	$(BIN)/python -m pytest -q tests

# the router, the coordinator and the workers on three hosts (network namespaces; root), mutual TLS
test-hosts: setup
	$(BIN)/python -m pytest -q tests/test_pipeline_bus.py -k three_hosts

demo: setup-run
	$(BIN)/firebim demo

bench: setup
	$(BIN)/python tools/bench.py
	$(BIN)/python tools/bench_queue.py

bench-queue: setup
	$(BIN)/python tools/bench_queue.py

bench-queue-pg: setup
	$(BIN)/python tools/bench_queue.py --postgres

bench-tls: setup
	$(BIN)/python tools/bench_tls.py

eval: setup
	$(BIN)/firebim eval
	$(MAKE) eval-localisers

lint: setup
	$(BIN)/python tools/gen_proto.py --lint
	$(BIN)/python -m compileall -q -x 'services/v1/' services tools tests
	$(BIN)/python -m pyflakes $$(find services tools tests -name '*.py' -not -path 'services/v1/*')
	$(BIN)/lint-imports

# The bundled model's training campaign (issue 15): `make model` continues it from the committed checkpoint
# for HOURS (default 10) in the foreground; `make model-bg` in the background (tools/train/ctl.sh pauses it).
FACES ?= $(HOME)/.cache/firebim/faces-v2
GUARD ?= $(HOME)/.cache/firebim/faces-classic-val
HOURS ?= 10
faces: setup
	@if [ ! -f $(GUARD)/counts.json ]; then \
	  $(BIN)/firebim synth-faces --out $(GUARD) --scenes 2 --seed 5000 --val-fraction 1.0 --look classic; fi
	@if [ ! -f $(FACES)/counts.json ]; then \
	  rm -rf $(FACES); mkdir -p $(FACES); \
	  $(BIN)/firebim synth-faces --out $(FACES) --part 0/2 & p0=$$!; \
	  $(BIN)/firebim synth-faces --out $(FACES) --part 1/2 & p1=$$!; \
	  wait $$p0 && wait $$p1 && $(BIN)/firebim synth-faces --out $(FACES) --merge; \
	else echo "faces: $(FACES) exists"; fi

# data v5-clutter (session 11): v2's 44 scenes plus room-scale clutter (textiles, pictures, screens, cabinets) and
# crops centred on it; rendered one scene at a time, resumably, at the lowest priority (~2 h on 2 cores), then the
# real photos' train split mixed in as for v4. Continue the campaign on it: make model-bg FACES=$(FACES_V5)
FACES_V5 ?= $(HOME)/.cache/firebim/faces-v5
REAL ?= ../shared/data/real/exit-signs-ccby
faces-v5: setup
	@if [ ! -f $(GUARD)/counts.json ]; then \
	  nice -n 19 $(BIN)/firebim synth-faces --out $(GUARD) --scenes 2 --seed 5000 --val-fraction 1.0 --look classic; fi
	OUT=$(FACES_V5)-render SCENES=44 JOBS=2 ARGS="--clutter 10 --clutter-crops 0.5" bash tools/train/render_faces.sh
	@if [ -f $(FACES_V5)/counts.json ]; then echo "faces-v5: $(FACES_V5) exists"; \
	elif [ -f $(REAL)/data.yaml ]; then $(BIN)/python tools/train/mix_data.py --faces $(FACES_V5)-render --real $(REAL) \
	  --repeat 10 --survey-pastes 10 --version v5-clutter --out $(FACES_V5); \
	else echo "faces-v5: no real photos at $(REAL): use $(FACES_V5)-render as it is"; fi

# data v6-household (session 19): v5 plus 8 scenes (seed 8000) with household things in the assets' signal colours
# (red and green items on the floor, towels, cooker panels, laptops: the real flat's false positives) and crops
# centred on them (~7 min on 2 cores); validation stays v5's faces. make model-bg FACES=$(FACES_V6)
FACES_HH ?= $(HOME)/.cache/firebim/faces-household
FACES_V6 ?= $(HOME)/.cache/firebim/faces-v6
HH_ARGS := --scenes 8 --seed 8000 --val-fraction 0.125 --clutter 10 --household 16 --clutter-crops 0.5
faces-v6: faces-v5
	@if [ ! -f $(FACES_HH)/counts.json ]; then \
	  rm -rf $(FACES_HH); mkdir -p $(FACES_HH); \
	  nice -n 19 $(BIN)/firebim synth-faces --out $(FACES_HH) $(HH_ARGS) --part 0/2 & p0=$$!; \
	  nice -n 19 $(BIN)/firebim synth-faces --out $(FACES_HH) $(HH_ARGS) --part 1/2 & p1=$$!; \
	  wait $$p0 && wait $$p1 && $(BIN)/firebim synth-faces --out $(FACES_HH) --merge; \
	else echo "faces-v6: $(FACES_HH) exists"; fi
	@if [ -f $(FACES_V6)/counts.json ]; then echo "faces-v6: $(FACES_V6) exists"; \
	elif [ -f $(REAL)/data.yaml ]; then $(BIN)/python tools/train/mix_data.py --faces $(FACES_V5)-render --real $(REAL) \
	  --repeat 10 --survey-pastes 10 --version v6-household --also $(FACES_HH) --out $(FACES_V6); \
	else echo "faces-v6: no real photos at $(REAL) to mix in (tools/train/mix_data.py needs them)"; exit 2; fi

# data v7-ceilings (session 21): v6's scenes with the real look's ceilings in plain white paint lit by the room's
# bounce light, as real ceilings are (`firebim synth-faces --plain-ceilings`; tools/measure_ceilings.py: ceiling/wall
# brightness 0.74 -> 0.97, the real flat 1.00) and half the smoke detectors low smooth domes (render.asset_version 2);
# validation stays v5's faces, so only v5's 4 validation scenes and v7's own 40 training scenes are rendered (not
# all of v5 and v6 first: 43 min on 2 cores on a fresh machine, session 22, instead of ~2 h), resumably.
# make model-bg FACES=$(FACES_V7)
FACES_V7 ?= $(HOME)/.cache/firebim/faces-v7
faces-v7: setup
	@if [ ! -f $(GUARD)/counts.json ]; then \
	  nice -n 19 $(BIN)/firebim synth-faces --out $(GUARD) --scenes 2 --seed 5000 --val-fraction 1.0 --look classic; fi
	OUT=$(FACES_V5)-render SCENES=44 JOBS=2 SPLIT=val ARGS="--clutter 10 --clutter-crops 0.5" \
	  bash tools/train/render_faces.sh
	OUT=$(FACES_V7)-render SCENES=44 JOBS=2 SPLIT=train ARGS="--clutter 10 --clutter-crops 0.5 --plain-ceilings" \
	  bash tools/train/render_faces.sh
	@if [ ! -f $(FACES_HH)-v7/counts.json ]; then \
	  rm -rf $(FACES_HH)-v7; mkdir -p $(FACES_HH)-v7; \
	  nice -n 19 $(BIN)/firebim synth-faces --out $(FACES_HH)-v7 $(HH_ARGS) --plain-ceilings --part 0/2 & p0=$$!; \
	  nice -n 19 $(BIN)/firebim synth-faces --out $(FACES_HH)-v7 $(HH_ARGS) --plain-ceilings --part 1/2 & p1=$$!; \
	  wait $$p0 && wait $$p1 && $(BIN)/firebim synth-faces --out $(FACES_HH)-v7 --merge; \
	else echo "faces-v7: $(FACES_HH)-v7 exists"; fi
	@if [ -f $(FACES_V7)/counts.json ]; then echo "faces-v7: $(FACES_V7) exists"; \
	elif [ -f $(REAL)/data.yaml ]; then $(BIN)/python tools/train/mix_data.py --faces $(FACES_V7)-render --real $(REAL) \
	  --repeat 10 --survey-pastes 10 --version v7-ceilings --also $(FACES_HH)-v7 --val-from $(FACES_V5)-render \
	  --out $(FACES_V7); \
	else echo "faces-v7: no real photos at $(REAL) to mix in (tools/train/mix_data.py needs them)"; exit 2; fi

train-setup:
	bash tools/train/setup.sh

# the second-stage verifier (firebim.segment.verify): the bundled detector's proposals on the v5 faces, labelled;
# five fresh scenes (seed 7000, never trained on) to calibrate the combination; then PyTorch training (~1 h CPU)
CALIB ?= $(HOME)/.cache/firebim/faces-calib
verifier: setup train-setup faces-v5
	@[ -f build/verifier/data.npz ] || $(BIN)/python tools/train/verifier_data.py --faces $(FACES_V5) \
	  --out build/verifier/data.npz --train-images 6000 --real $(REAL)
	@[ -f $(CALIB)/counts.json ] || nice -n 5 $(BIN)/firebim synth-faces --out $(CALIB) --scenes 5 --seed 7000 \
	  --val-fraction 1.0 --clutter 10 --clutter-crops 0.5
	@[ -f build/verifier/calib.npz ] || $(BIN)/python tools/train/verifier_data.py --faces $(CALIB) \
	  --out build/verifier/calib.npz --train-images 0 --real none --val-group calib
	.venv-train/bin/python tools/train/verifier.py --data build/verifier/data.npz --data build/verifier/calib.npz \
	  --out build/verifier/firebim-verifier.onnx --json build/verifier/firebim-verifier.json

model: setup train-setup faces
	nice -n 15 .venv-train/bin/python tools/train/train.py --data $(FACES) --guard-data $(GUARD) --promote-check \
	  $$([ -f models/firebim-yolov8n-seg.pt ] && echo --resume) --hours $(HOURS)

model-bg: setup train-setup faces
	HOURS=$(HOURS) FACES=$(FACES) GUARD=$(GUARD) bash tools/train/campaign.sh

# real photographs (../shared/data, when present): recall and precision as photographed and at survey scale
eval-real: setup
	$(BIN)/python tools/eval_real.py

# the detector alone, then as a survey judges (with the verifier); instances under 8 / 12 / 16 px ignored in turn;
# then the same validation scenes in v7's look (plain white ceilings, low smoke domes) when make faces-v7val made them
FACES_V7VAL ?= $(HOME)/.cache/firebim/faces-v7val-render
eval-faces: setup
	$(BIN)/python tools/ap_by_size.py --data $(FACES_V7)
	$(BIN)/python tools/ap_by_size.py --data $(FACES_V7) --verifier
	@if [ -f $(FACES_V7VAL)/counts.json ]; then $(BIN)/python tools/ap_by_size.py --data $(FACES_V7VAL) --verifier; \
	else echo "eval-faces: no v7-look validation faces ($(FACES_V7VAL)): make faces-v7val renders them (~5 min)"; fi

# v5's 4 validation scenes (the campaign's validation faces) rendered in v7's look, the look the campaign trains on
faces-v7val: setup
	OUT=$(FACES_V7VAL) SCENES=44 JOBS=2 SPLIT=val ARGS="--clutter 10 --clutter-crops 0.5 --plain-ceilings" \
	  bash tools/train/render_faces.sh

clean:
	rm -rf build .pytest_cache

.PHONY: eval-localisers measure-sfm bench-sfm-workers int8 eval-align eval-faces faces-v7val
# the automatic alignment on walks in the shared real models (scenes/shared/*.yaml; rendered and reconstructed
# once, cached in ~/.cache/firebim), then the reference scenes with disturbed starts
eval-align: setup
	$(BIN)/python tools/measure_alignment.py scenes/shared/fzk-haus.yaml
	$(BIN)/python tools/measure_alignment.py scenes/shared/duplex-level-1.yaml
	$(BIN)/python tools/measure_alignment.py scenes/shared/duplex-level-1.yaml --spaces 'A1*'
	$(BIN)/python tools/measure_alignment.py scenes/shared/duplex-level-2.yaml --spaces 'A2*'
	$(BIN)/python tools/measure_alignment.py case-one case-two --trials 4

measure-sfm: setup
	$(BIN)/python tools/measure_sfm.py case-one case-two --subsets 50 --stack-cache

# SfM's scale-out (#17): one and two reconstruct workers of one thread each on case-one's first 40 frames, beside
# the one-task path in the same run (pause other work first)
bench-sfm-workers: setup
	$(BIN)/python tools/bench_sfm_workers.py case-one --first 40 --workers 1,2

# INT8 variant (build/, not committed): speed and agreement vs fp32; mAP of both when the optional
# training environment exists (make model creates it)
int8: setup
	$(BIN)/python tools/quantize.py
	if [ -x .venv-train/bin/python ]; then .venv-train/bin/python tools/train/val_onnx.py --data $(FACES) \
	  models/firebim-yolov8n-seg.onnx build/firebim-yolov8n-seg.int8.onnx; fi

eval-localisers: setup
	$(BIN)/python tools/eval_localisers.py case-one case-two --masks gt
	$(BIN)/python tools/eval_localisers.py case-one case-two --masks model
