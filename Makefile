# vsexp: every target installs what it needs into .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
RESULTS ?= results

.PHONY: install test lint bench figures studies clean

# ViSP's Klimt image (experiments/exercises/visp_photometric.toml reads it): Debian's
# visp-images-data, installed where root and apt-get can
VISP_IMAGES = dpkg -s visp-images-data >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && \
	command -v apt-get >/dev/null && echo "installing visp-images-data (ViSP's Klimt image)" && \
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
		--no-install-recommends visp-images-data >/dev/null; } || \
	echo "visp-images-data is missing and cannot be installed here: visp_photometric.toml \
cannot read its Klimt image (visp_photometric_camera.toml runs without it)"

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

## test: lint, then the whole suite (engine, store, runner with real workers, Dask, report,
## the page in headless Chromium, which is installed from the Debian packages where missing),
## in two processes (pytest-xdist), each test file whole in one of them
test: $(STAMP)
	$(BIN)/ruff check vsexp tests bench
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		echo "installing chromium (the page's browser test needs it)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
			--no-install-recommends chromium; \
	else \
		echo "chromium is missing and cannot be installed here (needs root and apt-get):"; \
		echo "  run 'sudo apt-get install chromium' (or make test as root); the browser test"; \
		echo "  tests/test_page_browser.py fails without it"; \
	fi
	@$(VISP_IMAGES)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check vsexp tests bench

## bench: every script runs (the exit code says whether any target was missed): engine
## throughput against a plain-loop baseline, the runner's overhead, the
## time and memory of planning sweeps of 10^6 and 10^7 episodes, the parent's cost per
## episode of planning and preparing chunks, the first run with an empty numba cache against
## the same run with a warm one (bench_first_run.py), and the peak memory of every reader of a
## store of 10^6 and 10^7 runs (bench_readers.py)
## bench_trees.py: the engine of the reference commits against this tree, and ViSP's vpServo
## (Debian's libvisp-vs-dev, installed where root and apt-get can); bench_photometric.py:
## photometric servoing at 320 x 240 and rendered-disc servoing, at B = 1 and the fastest batch
## size, on one core, against ViSP's photometric example (libvisp-robot-dev); tables also in
## bench/out/*.md. Every case with a target goes to one table, bench/out/summary.md, and the
## README's performance table is made from it (bench/results.py); bench_scale.py: the 10^6-episode
## sweep on 2 workers against the engine on one core, 10^5 and 10^7 (linear cost, the parent's
## memory)
bench: $(STAMP)
	@$(VISP_IMAGES)
	@dpkg -s libvisp-vs-dev >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
		echo "installing libvisp-vs-dev (the ViSP baseline of bench/bench_trees.py)" && \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
			--no-install-recommends libvisp-vs-dev g++ >/dev/null; } || \
		echo "ViSP is not installed and cannot be here: bench/bench_trees.py skips its baseline"
	@dpkg -s libvisp-robot-dev >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
		echo "installing libvisp-robot-dev (vpImageSimulator: the anchor of bench/bench_photometric.py)" && \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
			--no-install-recommends libvisp-robot-dev libvisp-vs-dev g++ >/dev/null; } || \
		echo "ViSP's robot module is not installed and cannot be here: bench/bench_photometric.py skips its anchor"
	@status=0; $(BIN)/python bench/results.py reset; \
	for script in engine trees runner plan chunks cli first_run readers photometric notebook scale; do \
		echo "$(BIN)/python bench/bench_$$script.py"; \
		$(BIN)/python bench/bench_$$script.py || { echo "bench_$$script: failed, or missed a target"; status=1; }; \
	done; \
	$(BIN)/python bench/results.py write || status=1; \
	exit $$status

# Run every experiment of the folders $(1), in order, resuming what is stored, then rebuild the
# report; the page is built even if one experiment fails. The exit code is non-zero if a run
# failed or any expectation on the page (every stored experiment's, re-checked) fails: the page
# says at the top how many hold. $(2) names the page.
CHAPTER ?= experiments/chapter
EXERCISES ?= experiments/exercises
define run_folder
	@status=0; \
	for f in $(addsuffix /*.toml,$(1)); do \
		$(BIN)/vsexp run "$$f" --results $(RESULTS) --workers 2 --quiet || { echo "FAILED: $$f"; status=1; }; \
	done; \
	$(BIN)/vsexp report --all --results $(RESULTS) || status=1; \
	echo "$(2): file://$(abspath $(RESULTS))/index.html"; \
	exit $$status
endef

## figures: run every chapter experiment and rebuild the report
figures: $(STAMP)
	$(call run_folder,$(CHAPTER),The chapter's figures)

## studies: the chapter's experiments first (they share the page, which needs them), then every
## exercise study, and rebuild the report once
studies: $(STAMP)
	@$(VISP_IMAGES)
	$(call run_folder,$(CHAPTER) $(EXERCISES),The studies)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
