# neuroanimator — two commands do everything on a fresh machine:
#   make demo   creates .venv, installs, runs the main job
#   make test   creates .venv if needed, installs, runs the tests
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-fallback lint bench web zoo zoo-pendulum zoo-truck zoo-lander zoo-dolphin system clean

# System libraries for MuJoCo's offscreen renderer (EGL/Mesa) and video, Chromium for the
# viewer's browser tests (Debian's package: no browser is downloaded), and node/npm to build the
# viewer where no npm is on the PATH; installed when missing.
SYSTEM_PKGS := libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2 libosmesa6 libglfw3 ffmpeg chromium
system:
	@missing=""; for p in $(SYSTEM_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	command -v npm >/dev/null 2>&1 || missing="$$missing nodejs npm"; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(BIN)/python:
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found (Python 3.11 is required)"; exit 1; }
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	@touch $(STAMP)

# The live viewer (web/: three.js, onnxruntime-web, vite), built into the package, which serves it.
VIEWER := src/neuroanimator/viewer_app/index.html
$(VIEWER): web/package.json web/package-lock.json web/vite.config.js web/index.html $(wildcard web/src/*)
	cd web && npm ci --no-audit --no-fund --loglevel=error && npm run build --silent
	@touch $@
web: $(VIEWER)

demo: system $(STAMP) $(VIEWER)
	MUJOCO_GL=egl $(BIN)/neuroanimator demo

# One pytest worker per core (at most 4: each holds a few GiB), a test file per worker, so
# that a module's fixtures (the demo's run, the viewer's browser) are made once.
XDIST := -n auto --maxprocesses=4 --dist loadfile
test: system $(STAMP) $(VIEWER)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q $(XDIST)

# The same rollout and control tests with the host kernel switched off (the XLA fallback that
# machines without numba, or with NEUROANIMATOR_KERNEL=xla, run).
test-fallback: system $(STAMP)
	NEUROANIMATOR_KERNEL=xla MUJOCO_GL=egl $(BIN)/python -m pytest -q $(XDIST) tests/test_emulator.py \
	  tests/test_freebody.py tests/test_hierarchy.py tests/test_kernel.py

test-slow: system $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

bench: $(STAMP)
	$(BIN)/neuroanimator bench --all

# Retrain the shipped emulators from scratch with the project's own commands (the same
# commands are recorded in each src/neuroanimator/zoo/MODEL/emulator.json). Deterministic.
zoo: zoo-pendulum zoo-truck zoo-lander zoo-dolphin

ZOO := src/neuroanimator/zoo
zoo-pendulum: $(STAMP)
	$(BIN)/neuroanimator generate pendulum --out runs/pendulum.h5 --trajectories 131072 --steps 40 --seed 1 --chunk 1024
	$(BIN)/neuroanimator train pendulum --data runs/pendulum.h5 --out runs/pendulum-silu-stage1 \
	  --hidden 128,128 --activation silu --delta kinematic --batch-size 512 --steps-per-epoch 500 \
	  --max-epochs 3000 --max-seconds 720 --patience 40 --decay-patience 20 --seed 0
	$(BIN)/neuroanimator train pendulum --data runs/pendulum.h5 --out $(ZOO)/pendulum \
	  --init runs/pendulum-silu-stage1 --unroll 4 --lr 3e-5 --batch-size 256 --steps-per-epoch 250 \
	  --max-seconds 600 --patience 30 --decay-patience 10 --seed 0
	$(BIN)/neuroanimator generate pendulum --out runs/pendulum-heldout.h5 --trajectories 4096 --steps 40 --seed 3 --chunk 1024
	$(BIN)/neuroanimator uncertainty $(ZOO)/pendulum --data runs/pendulum-heldout.h5

zoo-truck: $(STAMP)
	$(BIN)/neuroanimator generate truck --out runs/truck.h5 --trajectories 8192 --steps 24 --seed 1 --chunk 512
	$(BIN)/neuroanimator train truck --data runs/truck.h5 --out $(ZOO)/truck \
	  --hidden 128,128 --activation tanh --delta kinematic --batch-size 512 --steps-per-epoch 500 \
	  --max-seconds 300 --patience 16 --decay-patience 8 --seed 0
	$(BIN)/neuroanimator train truck --data runs/truck.h5 --out runs/truck-u8 \
	  --init $(ZOO)/truck --unroll 8 --lr 3e-5 --batch-size 128 --steps-per-epoch 250 \
	  --max-seconds 540 --patience 30 --decay-patience 10 --seed 0
	cp runs/truck-u8/emulator.json runs/truck-u8/weights.npz $(ZOO)/truck/
	$(BIN)/neuroanimator generate truck --out runs/truck-heldout.h5 --trajectories 2048 --steps 24 --seed 3 --chunk 512
	$(BIN)/neuroanimator uncertainty $(ZOO)/truck --data runs/truck-heldout.h5

# The lander: data ~3.5-8 min, then a one-step stage (~8.5 min on two cores, stops by itself: 40
# epochs without progress; 487 epochs) and three unrolled stages of 4, 8 and 16 super steps
# (0.5, 1 and 2 s windows: ~4, 10 and 9 min). 20 % of the trajectories are landing approaches
# (see the Lander docstring). Retrained on 2026-12-24 with SiLU units and the longer unrolled
# stages: the median error at 1 / 2 s went 1.34 / 5.46 % (tanh, 4-step stage) -> 1.14 / 4.53 %
# (SiLU, 4-step) -> 1.10 / 4.20 % (8-step) -> 1.01 / 3.90 % (16-step). Every stage stopped by
# itself except the 8-step one, which reached its 600 s limit after 258 epochs (on a faster or
# slower machine, `--max-epochs 258` in place of the limit runs the same epochs; not rerun to
# check). The shipped one is the last stage's output copied into the zoo, as its emulator.json
# records.
zoo-lander: $(STAMP)
	$(BIN)/neuroanimator generate lander --out runs/lander-x4.h5 --trajectories 81920 --steps 32 --seed 1 --chunk 1024
	$(BIN)/neuroanimator train lander --data runs/lander-x4.h5 --out runs/lander-silu \
	  --hidden 128,128 --activation silu --delta kinematic --batch-size 512 --steps-per-epoch 500 \
	  --max-epochs 3000 --max-seconds 1500 --patience 40 --decay-patience 20 --seed 0
	$(BIN)/neuroanimator train lander --data runs/lander-x4.h5 --out runs/lander-silu-u4 \
	  --init runs/lander-silu --unroll 4 --lr 3e-5 --batch-size 256 --steps-per-epoch 250 \
	  --max-seconds 600 --patience 30 --decay-patience 10 --seed 0
	$(BIN)/neuroanimator train lander --data runs/lander-x4.h5 --out runs/lander-silu-u8 \
	  --init runs/lander-silu-u4 --unroll 8 --lr 3e-5 --batch-size 128 --steps-per-epoch 250 \
	  --max-seconds 600 --patience 30 --decay-patience 10 --seed 0
	$(BIN)/neuroanimator train lander --data runs/lander-x4.h5 --out runs/lander-silu-u16 \
	  --init runs/lander-silu-u8 --unroll 16 --lr 3e-5 --batch-size 64 --steps-per-epoch 250 \
	  --max-seconds 600 --patience 30 --decay-patience 10 --seed 0
	cp runs/lander-silu-u16/emulator.json runs/lander-silu-u16/weights.npz $(ZOO)/lander/
	$(BIN)/neuroanimator generate lander --out runs/lander-heldout.h5 --trajectories 2048 --steps 32 --seed 3 --chunk 1024
	$(BIN)/neuroanimator uncertainty $(ZOO)/lander --data runs/lander-heldout.h5

# The dolphin: data ~7.5 min, stage 1 ~9.5 min, stage 2 (unrolled 8 super steps, which is what
# keeps 8 s rollouts from rest stable) ~4.5 min, on two cores shared with another training run;
# both stages stop by themselves (learning rate decayed; patience), not at --max-seconds.
# The shipped one was trained with stage 2 --out runs/dolphin-rest-u8 and copied into the zoo,
# as its emulator.json records. The data file is named for the typical-use distribution with starts
# from rest (an older runs/dolphin.h5 holds the distribution without them).
zoo-dolphin: $(STAMP)
	$(BIN)/neuroanimator generate dolphin --out runs/dolphin-rest.h5 --trajectories 1024 --steps 48 --seed 1 --chunk 256
	$(BIN)/neuroanimator train dolphin --data runs/dolphin-rest.h5 --out runs/dolphin-rest \
	  --hidden 128 --activation tanh --delta kinematic --batch-size 256 --steps-per-epoch 300 \
	  --max-seconds 1500 --patience 10 --decay-patience 4 --seed 0
	$(BIN)/neuroanimator train dolphin --data runs/dolphin-rest.h5 --out $(ZOO)/dolphin \
	  --init runs/dolphin-rest --unroll 8 --lr 3e-4 --batch-size 128 --steps-per-epoch 100 \
	  --max-seconds 420 --patience 8 --decay-patience 3 --seed 0
	$(BIN)/neuroanimator generate dolphin --out runs/dolphin-heldout.h5 --trajectories 1024 --steps 48 --seed 3 --chunk 256
	$(BIN)/neuroanimator uncertainty $(ZOO)/dolphin --data runs/dolphin-heldout.h5

clean:
	rm -rf $(VENV) demo-output .pytest_cache web/node_modules src/neuroanimator/viewer_app
