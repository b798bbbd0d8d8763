# drops — the two commands a newcomer needs:  `make run SEQ=demo`  and  `make test`.
# Set-up is idempotent: .venv is (re)built only when requirements.txt or pyproject.toml change.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
DROPS  := $(VENV)/bin/drops
STAMP  := $(VENV)/.installed
SEQ    ?= demo
PROFILE ?= cpu
ARGS   ?=
SHOTS  ?=
# test workers (pytest-xdist): auto = one per core, at most 8 (each imports torch: ≈ 0.4 GB); TEST_JOBS=0 runs the
# tests in this process
TEST_JOBS ?= auto

.PHONY: setup run test lint format test-slow test-slurm test-browser test-blender bench demo status clean-artifacts

$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

setup: $(STAMP)

# Generates the built-in demo scene when SEQ=demo and it is missing, then runs every stage (cached stages are skipped).
run: $(STAMP)
	@if [ "$(SEQ)" = "demo" ] && [ ! -f "$${DROPS_SCENES:-scenes}/demo/scene.json" ]; then \
		$(DROPS) prepare demo --out "$${DROPS_SCENES:-scenes}/demo"; fi
	$(DROPS) run $(SEQ) --profile $(PROFILE) $(ARGS)

# Lint, format and the import layers first (seconds; docs/architecture.md), then the tests, a test file per worker at
# a time (TEST_JOBS of them; a file's module fixtures are built once); pytest's exit 5 ("no tests collected") is a
# failure, not a pass.
test: $(STAMP) lint
	@$(PY) -m pytest -q -n $(TEST_JOBS) --maxprocesses 8 --dist loadfile $(ARGS); rc=$$?; if [ $$rc -eq 5 ]; then echo "no tests collected" >&2; exit 1; fi; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports --no-cache

# Rewrites the sources: import order and other safe lint fixes, then the formatter (the AST, and so every cache key,
# stays the same under formatting).
format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow $(ARGS)

# drops batch against a real single-node Slurm (tools/slurm-local.sh; needs root; skipped with the reason otherwise)
test-slurm: $(STAMP)
	$(PY) -m pytest -q -m slurm $(ARGS)

# `drops view` end to end in headless Chromium (installs chromium + chromium-driver with apt-get when root, skips
# saying why when no browser can start); screenshots into $(SHOTS) when set.
test-browser: $(STAMP)
	DROPS_SCREENSHOTS=$(SHOTS) $(PY) -m pytest -q -m slow -rs tests/viewer/test_viewer_browser.py $(ARGS)

# animated.glb / animated.usdc imported, played and rendered in Blender itself (tests/mesh/test_blender.py): installs
# Blender as a Python module (bpy 4.5 LTS, Python 3.11) into its own environment when missing; the test skips,
# saying why, when bpy cannot be installed or imported (install log: .venv-blender.log).
BLENDER_VENV := .venv-blender
BPY ?= bpy==4.5.18
test-blender: $(STAMP)
	@$(BLENDER_VENV)/bin/python -c "import bpy" 2>/dev/null || { echo "installing $(BPY) into $(BLENDER_VENV) ..."; \
		( $(PYTHON) -m venv $(BLENDER_VENV) && $(BLENDER_VENV)/bin/pip install --quiet "$(BPY)" numpy ) \
		> $(BLENDER_VENV).log 2>&1 || echo "test-blender: $(BPY) could not be installed (see $(BLENDER_VENV).log)" >&2; }
	DROPS_BLENDER_PYTHON=$(BLENDER_VENV)/bin/python $(PY) -m pytest -q -m blender -rs tests/mesh/test_blender.py $(ARGS)

status: $(STAMP)
	$(DROPS) status $(SEQ)

demo: $(STAMP)
	$(DROPS) prepare demo --out "$${DROPS_SCENES:-scenes}/demo"

bench: $(STAMP)
	$(PY) bench/rasterizer.py

# The CUDA check (issue 19, bench/gpu_check.sh): installs the pinned CUDA torch + gsplat into $(PYTHON) (a CUDA
# machine brings its own python; no .venv), runs the cuda tests, gsplat against the CPU kernel, the rasteriser
# timings and the paper-profile demo; report in outputs/gpu_check/gpu_check.{json,md}. Without a GPU: a dry run.
.PHONY: gpu-check
gpu-check:
	PYTHON=$(PYTHON) bash bench/gpu_check.sh --out outputs/gpu_check $(ARGS)
