# Everything a user or CI needs: `make reproduce` and `make test` create the environment when missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SDM := $(VENV)/bin/sdmtool
STAMP := $(VENV)/.installed

.PHONY: venv lock test lint bench fuzz reproduce calibrate calibrate-check clean

# Every installed version comes from constraints.txt (the lock): the byte-for-byte recordings test
# needs the encoders the shipped files were written with (datasets/recordings.versions.json).
LOCK := constraints.txt

venv: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c $(LOCK) -e '.[dev]'
	touch $(STAMP)
	@echo "sdmtool is installed in $(VENV)/bin; put it on the PATH with: source $(VENV)/bin/activate"

# The test files spread over every core (pytest-xdist); a file's tests stay on one worker, so its
# module fixtures (the regenerated recordings, the test cluster) are built once. Files go out longest
# first (tests/conftest.py orders them; xdist's own reorder, by number of tests, is off). TEST_WORKERS=0: one process.
TEST_WORKERS ?= auto
test: venv
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadscope --no-loadscope-reorder

# The long fuzz run: 50 times the inputs `make test` tries (14,000 inputs, 17,000 runs, 2.5 to 6
# minutes on two shared cores), a fixed seed; it prints how many inputs of each kind were tried and how
# many broke a rule (docs/reliability.md).
FUZZ_SCALE ?= 50
FUZZ_SEED ?= 0
fuzz: venv
	SDMTOOL_FUZZ_SCALE=$(FUZZ_SCALE) $(PY) -m pytest tests/fuzz -p no:cacheprovider --hypothesis-seed=$(FUZZ_SEED)

# ruff, then the layers (import-linter's contracts in pyproject.toml: no upward import, no cycle).
lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports

bench: venv
	$(PY) -m benchmarks

# The main job: reference recordings (reused when present and hash-identical) -> datasets ->
# every shipped recipe -> reports/. Deterministic: a rerun gives identical tables and figures.
REC := datasets/recordings
NAV := $(REC)/navigation
NAVP := $(REC)/navigation_paper
COND := $(REC)/conditions
ARM := $(REC)/manipulation
PANDA := $(REC)/panda
PANDA_JOINTS := panda_joint1,panda_joint2,panda_joint3,panda_joint4,panda_joint5,panda_joint6,panda_joint7
# The reports: `main` is reports/ itself, of MAIN_RECIPES; each other one is reports/<recipe>/
# (both built in STAGE first, below).
# Recipes and reports run side by side, one lane per core, each report as soon as its recipes are
# done (a make graph over the stamps in results/.made): each is its own seeded process, so the
# lanes change no figure. Started longest first (recipe and report together), so the lanes
# finish together. Their numba threads share the cores: passive OpenMP threads sleep instead of
# spinning while the other lane's process needs the core.
MAIN_RECIPES := table4 table4_arena replay robustness
REPORTS := baselines drive main table4_calibrated arm_baselines family step_backs manipulation_spread panda encodings panda_closest radius theory manipulation navigation
REPRODUCE_JOBS ?= $(shell nproc 2>/dev/null || getconf _NPROCESSORS_ONLN 2>/dev/null || echo 1)
MADE := results/.made
# The reports are built in STAGE (.reproduce/reports) and swapped in whole at the end, keeping
# reports/README.md: a run stopped part way (a failed recipe, a timeout, Ctrl-C) leaves reports/ as
# it was, and the next run starts STAGE afresh. The swap is two renames with the signals ignored.
STAGE_ROOT := .reproduce
STAGE := $(STAGE_ROOT)/reports

reproduce: venv
	@cd $(REC) && sha256sum --check --quiet ../recordings.sha256 2>/dev/null || { \
	  echo "reference recordings missing or changed: regenerating"; cd $(CURDIR) && \
	  $(SDM) simulate navigation --out $(NAV) --seed 0 --force >/dev/null && \
	  $(SDM) simulate navigation --testbed paper --out $(NAVP) --seed 0 --force >/dev/null && \
	  $(SDM) simulate navigation --conditions other --out $(COND) --seed 0 --force >/dev/null && \
	  $(SDM) simulate manipulation --out $(ARM) --seed 0 --force >/dev/null && \
	  $(SDM) simulate manipulation --arm panda --out $(PANDA) --seed 0 --force >/dev/null; }
	$(SDM) ingest $(NAV)/lizard_learn $(NAV)/lizard_repeat?.bag $(NAV)/lizard_robust?.bag $(NAV)/lizard_other.mcap --kind navigation \
	  --image-topic /camera/image_raw/compressed --out datasets/lizard --force
	$(SDM) ingest $(NAVP)/lizard_learn $(NAVP)/lizard_repeat?.bag --kind navigation \
	  --image-topic /camera/image_raw/compressed --out datasets/lizard_paper --force
	$(SDM) ingest $(COND)/arena_learn.mcap $(COND)/arena_other.mcap --kind navigation --out datasets/conditions --force
	$(SDM) ingest $(ARM)/pa10_learn $(ARM)/pa10_noisy.bag $(ARM)/pa10_starts_near.mcap $(ARM)/pa10_starts_far.bag \
	  --kind manipulation --out datasets/pa10 --force
	$(SDM) ingest $(PANDA)/panda_learn $(PANDA)/panda_noisy.bag $(PANDA)/panda_starts_near.bag $(PANDA)/panda_starts_far \
	  --kind manipulation --joints $(PANDA_JOINTS) --out datasets/panda --force
	rm -rf results $(STAGE_ROOT)
	mkdir -p $(MADE) $(STAGE)
	OMP_WAIT_POLICY=PASSIVE $(MAKE) --no-print-directory -j $(REPRODUCE_JOBS) \
	  $(addprefix $(MADE)/report-,$(REPORTS))
	trap '' HUP INT TERM; set -e; \
	  if [ -e reports/README.md ]; then cp -p reports/README.md $(STAGE)/README.md; fi; \
	  if [ -d reports ]; then mv reports $(STAGE_ROOT)/previous; fi; \
	  mv $(STAGE) reports || { mv $(STAGE_ROOT)/previous reports; exit 1; }; rm -rf $(STAGE_ROOT)

# The long route of reports/baselines/ (3,000 learnt views under other conditions) is simulated,
# not shipped (the shipped recordings stay small): rendered again only when the simulator changes,
# kept in .cache/ between runs; it is rendered and ingested in a lane of its own beside the others.
LONG_FRAMES := 3000
LONG_REC := .cache/recordings/hall$(LONG_FRAMES)
$(LONG_REC)/.made: $(wildcard sdmtool/sim/*.py) $(wildcard sdmtool/sources/write.py)
	mkdir -p $(LONG_REC)
	$(SDM) simulate navigation --conditions other --frames $(LONG_FRAMES) --camera 160x120 --seed 0 \
	  --out $(LONG_REC) --force >/dev/null
	touch $@

$(MADE)/dataset-long: $(LONG_REC)/.made
	$(SDM) ingest $(LONG_REC)/hall$(LONG_FRAMES)_learn.mcap $(LONG_REC)/hall$(LONG_FRAMES)_other.mcap \
	  --kind navigation --out datasets/hall$(LONG_FRAMES) --force >/dev/null
	touch $@

$(MADE)/run-baselines: $(MADE)/dataset-long

.PRECIOUS: $(MADE)/run-%
$(MADE)/run-%:
	$(SDM) run recipes/$*.toml --out results --quiet
	touch $@

$(MADE)/report-main: $(addprefix $(MADE)/run-,$(MAIN_RECIPES))
	$(SDM) report $(addprefix results/,$(MAIN_RECIPES)) --out $(STAGE) --format md,csv,tex
	touch $@

$(MADE)/report-%: $(MADE)/run-%
	$(SDM) report results/$* --out $(STAGE)/$* --format md,csv
	touch $@

# A deliberate upgrade (datasets/README.md): resolve the newest versions pyproject.toml allows in a
# throwaway environment, pin them all in the lock, rebuild .venv from it, then regenerate the
# reference recordings, their checksums and recordings.versions.json with those versions.
lock:
	@tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT && \
	  $(PYTHON) -m venv "$$tmp/venv" && "$$tmp/venv/bin/python" -m pip install -q --upgrade pip && \
	  "$$tmp/venv/bin/python" -m pip install -q -e '.[dev]' && \
	  { echo "# The lock: written by 'make lock' (Python $$("$$tmp/venv/bin/python" -c 'import platform; print(platform.python_version())'), $$(uname -m)); do not edit by hand."; \
	    "$$tmp/venv/bin/python" -m pip freeze --exclude-editable; } > $(LOCK).new && \
	  mv $(LOCK).new $(LOCK)
	$(MAKE) venv
	$(SDM) simulate navigation --out $(NAV) --seed 0 --force >/dev/null
	$(SDM) simulate navigation --testbed paper --out $(NAVP) --seed 0 --force >/dev/null
	$(SDM) simulate navigation --conditions other --out $(COND) --seed 0 --force >/dev/null
	$(SDM) simulate manipulation --out $(ARM) --seed 0 --force >/dev/null
	$(SDM) simulate manipulation --arm panda --out $(PANDA) --seed 0 --force >/dev/null
	cd $(REC) && find . -type f \( -name '*.bag' -o -name '*.mcap' -o -name '*.yaml' \) | LC_ALL=C sort \
	  | xargs sha256sum > ../recordings.sha256
	$(PY) -c 'import json, pathlib; from importlib.metadata import version; \
	  p = pathlib.Path("datasets/recordings.versions.json"); \
	  p.write_text(json.dumps({name: version(name) for name in json.loads(p.read_text())}, indent=2) + "\n")'
	git status --short $(LOCK) datasets

# The two calibrated figures of the navigation domain (docs/simulation.md), each of Table IV's
# bitwise one-copy row: the arena's replayed repeat runs' sensor noise, on the distance to the
# closest location (recipes/replay.toml); the paper testbed's camera range, on the closest-to-mean
# increase of its autonomous runs (recipes/table4.toml).
calibrate: venv
	$(PY) -m sdmtool.calibration.simulator --testbed arena
	$(PY) -m sdmtool.calibration.simulator --testbed paper
# The one calibrated figure of the manipulation domain (sdmtool/encoding/units.py): the unit at which
# the learnt PA10 trajectory's sum-code has the paper's 22,384 bits.
	$(SDM) ingest $(ARM)/pa10_learn $(ARM)/pa10_noisy.bag $(ARM)/pa10_starts_near.mcap $(ARM)/pa10_starts_far.bag \
	  --kind manipulation --out datasets/pa10 --force >/dev/null
	$(PY) -m sdmtool.calibration.unit

# The shipped values' figures only (about 10 s of CPU each): each within 2 % of its target.
calibrate-check: venv
	$(PY) -m sdmtool.calibration.simulator --testbed arena --check
	$(PY) -m sdmtool.calibration.simulator --testbed paper --check

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .hypothesis results datasets/lizard datasets/lizard_paper datasets/pa10 datasets/panda datasets/conditions datasets/hall$(LONG_FRAMES) .reproduce .cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
