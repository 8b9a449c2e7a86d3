# Everything a user or CI needs: `make reproduce` and `make test` create the environment when missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SDM := $(VENV)/bin/sdmtool
STAMP := $(VENV)/.installed

.PHONY: venv test lint bench fuzz reproduce clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

test: venv
	$(PY) -m pytest

# The long fuzz run: 50 times the inputs `make test` tries (14,000 inputs, 17,000 runs, 2.5 to 6
# minutes on two shared cores), a fixed seed; it prints how many inputs of each kind were tried and how
# many broke a rule (docs/reliability.md).
FUZZ_SCALE ?= 50
FUZZ_SEED ?= 0
fuzz: venv
	SDMTOOL_FUZZ_SCALE=$(FUZZ_SCALE) $(PY) -m pytest tests/fuzz -p no:cacheprovider --hypothesis-seed=$(FUZZ_SEED)

lint: venv
	$(VENV)/bin/ruff check .

bench: venv
	$(PY) -m benchmarks

# The main job: reference recordings (reused when present and hash-identical) -> datasets ->
# every shipped recipe -> reports/. Deterministic: a rerun gives identical tables and figures.
REC := datasets/recordings
NAV := $(REC)/navigation
ARM := $(REC)/manipulation
RECIPES := table4 navigation manipulation encodings radius theory

reproduce: venv
	@cd $(REC) && sha256sum --check --quiet ../recordings.sha256 2>/dev/null || { \
	  echo "reference recordings missing or changed: regenerating"; cd $(CURDIR) && \
	  $(SDM) simulate navigation --out $(NAV) --seed 0 --force >/dev/null && \
	  $(SDM) simulate manipulation --out $(ARM) --seed 0 --force >/dev/null; }
	$(SDM) ingest $(NAV)/lizard_learn $(NAV)/lizard_test?.bag $(NAV)/lizard_other.mcap --kind navigation \
	  --image-topic /camera/image_raw/compressed --out datasets/lizard --force
	$(SDM) ingest $(ARM)/pa10_learn $(ARM)/pa10_noisy.bag $(ARM)/pa10_starts_near.mcap $(ARM)/pa10_starts_far.bag \
	  --kind manipulation --out datasets/pa10 --force
	rm -rf results reports/*/
	for r in $(RECIPES); do $(SDM) run recipes/$$r.toml --out results --quiet || exit 1; done
	$(SDM) report results/table4 --out reports --format md,csv,tex
	for r in navigation manipulation encodings radius theory; do \
	  $(SDM) report results/$$r --out reports/$$r --format md,csv || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .hypothesis results datasets/lizard datasets/pa10
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
