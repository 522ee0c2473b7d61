# lerobot-refertrack: setup, tests, lint, benchmarks and the demo.
VENV        ?= .venv
PY          := $(VENV)/bin/python
STAMP       := $(VENV)/.installed
TRACKERS    ?= trackers==2.6.1
ULTRALYTICS ?= ultralytics>=8.3,<9
export HF_HUB_OFFLINE       := 1
export YOLO_OFFLINE         := 1
export YOLO_AUTOINSTALL     := false
export YOLO_CONFIG_DIR      := $(CURDIR)/.cache/ultralytics
export MUJOCO_GL            ?= egl
export PYOPENGL_PLATFORM    ?= egl
export TOKENIZERS_PARALLELISM := false

# A Python >= 3.12 on PATH, else the newest 3.12+ under pyenv.
FIND_PY = for c in python3.13 python3.12 python3; do \
	  p=$$(command -v $$c 2>/dev/null) && $$p -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null && { echo $$p; exit 0; }; \
	done; \
	root=$$(pyenv root 2>/dev/null || echo $$HOME/.pyenv); \
	for p in $$(ls -d $$root/versions/3.1[2-9]*/bin/python3 2>/dev/null | sort -rV); do \
	  $$p -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null && { echo $$p; exit 0; }; \
	done; exit 1

# System libraries: EGL/Mesa for MuJoCo's offscreen rendering, FFmpeg's for torchcodec's video decoding (without
# them LeRobot falls back to PyAV after printing a traceback). Installed with apt-get when missing and we are root;
# a failure here is reported, not fatal: rendering then falls back to osmesa and decoding to PyAV.
SYSLIBS := libegl1 libgl1-mesa-dri libopengl0 libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 \
	libswscale6 libswresample4

.PHONY: setup sysdeps test test-all lint format bench demo retrain clean

setup: $(STAMP)

sysdeps:
	@missing=$$(for p in $(SYSLIBS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -z "$$missing" ]; then echo "system libraries present"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing: $$missing"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing) \
	    >/dev/null || echo "warning: apt-get could not install $$missing (rendering/decoding fall back)" >&2; \
	else echo "warning: missing system libraries: $$missing (install them with your package manager)" >&2; fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory sysdeps
	@PYBIN=$$($(FIND_PY)) || { echo "error: lerobot 0.6 needs Python >= 3.12; none found on PATH or under pyenv (\$$(pyenv root)/versions/3.12*). Install one, e.g. 'pyenv install 3.12'." >&2; exit 1; }; \
	echo "using $$PYBIN"; \
	[ -x $(PY) ] || $$PYBIN -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev,serve]"
	@# trackers (Apache-2.0 ByteTrack) asks for opencv-python 5.x, which clobbers lerobot's opencv-python-headless 4.x.
	@# Its other requirements are in our own dependencies, so it is installed without its own.
	$(PY) -m pip install -q --no-deps "$(TRACKERS)"
	@# The YOLO11 detector (the 'yolo' extra; AGPL, never in the core install) is installed here so its tests run.
	@# ultralytics too asks for opencv-python (5.x, without HOGDescriptor): installed without its own requirements,
	@# its other ones as the extra lists them.
	$(PY) -m pip install -q --no-deps "$(ULTRALYTICS)" "ultralytics-thop>=2.2.3"
	$(PY) -m pip install -q "polars>=0.20"
	$(PY) -c "import cv2, trackers, ultralytics, lerobot_policy_refertrack; assert hasattr(cv2, 'HOGDescriptor'), cv2.__version__"
	@touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: $(STAMP)
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

bench: $(STAMP)
	$(VENV)/bin/refertrack-bench policy
	$(VENV)/bin/refertrack-bench sim
	$(VENV)/bin/refertrack-bench data

# The whole path on a CPU in a few minutes (1.8 min on the idle 2-core dev machine): collect expert episodes and
# Refer-QA samples, mix them, train the tiny policy a little with lerobot-train, evaluate it with lerobot-eval, and
# draw one episode with boxes.
# The policy is barely trained: this shows the pipeline, not the method's numbers.
DEMO        ?= outputs/demo
DEMO_STEPS  ?= 40
demo: $(STAMP)
	rm -rf $(DEMO)
	$(VENV)/bin/refertrack-collect --output $(DEMO)/nav --num_episodes 4 --mix 1:2:1 --image_size 128 --num_slots 8 \
		--workers 2 --max_episode_steps 120
	$(VENV)/bin/refertrack-referqa --output $(DEMO)/qa --num_images 40 --image_size 128 --num_slots 8
	$(VENV)/bin/refertrack-mix --nav $(DEMO)/nav --qa $(DEMO)/qa --output $(DEMO)/mix --qa_per_nav 0.25
	$(VENV)/bin/lerobot-train --config_path=configs/train_tiny.json --dataset.root=$(DEMO)/mix \
		--steps=$(DEMO_STEPS) --batch_size=4 --save_freq=$(DEMO_STEPS) --log_freq=10 --output_dir=$(DEMO)/train
	$(VENV)/bin/lerobot-eval --policy.path=$(DEMO)/train/checkpoints/last/pretrained_model --env.type=evt_track \
		--env.task=DT --env.image_size=128 --env.num_slots=8 --env.episode_length=100 --eval.n_episodes=2 \
		--eval.batch_size=2 --seed=0 --output_dir=$(DEMO)/eval
	$(VENV)/bin/refertrack-demo --policy-path $(DEMO)/train/checkpoints/last/pretrained_model --task DT \
		--max-steps 100 --out $(DEMO)
	@echo "demo: videos in $(DEMO)/eval/videos, frames with boxes in $(DEMO)/episode_DT_0.{mp4,png}"

# Retrains the tiny model from nothing, end to end (collect with executed-command noise, Refer-QA, mix, lerobot-train,
# DAgger rounds with the oracle, then refertrack-bench eval on the three val suites for every method and instruction
# set). The knobs are environment variables read by scripts/retrain.sh (R, NAV_EPISODES, STEPS, DAGGER_ROUNDS, ...).
retrain: $(STAMP)
	BIN=$(VENV)/bin scripts/retrain.sh

clean:
	rm -rf $(VENV) .cache .pytest_cache build *.egg-info
