# vsexp: every target installs what it needs into .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
RESULTS ?= results

.PHONY: install test lint bench figures studies clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

## test: lint, then the whole suite (engine, store, runner with real workers, Dask, report)
test: $(STAMP)
	$(BIN)/ruff check vsexp tests bench
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check vsexp tests bench

## bench: engine throughput against a plain-loop baseline, then the runner's overhead
bench: $(STAMP)
	$(BIN)/python bench/bench_engine.py
	@if [ -f bench/bench_runner.py ]; then $(BIN)/python bench/bench_runner.py; fi

## figures: run every chapter experiment (resuming what is stored) and rebuild the report;
## the page is built even if one experiment fails, and the exit code then says so
figures: $(STAMP)
	@status=0; \
	for f in experiments/chapter/*.toml; do \
		$(BIN)/vsexp run "$$f" --results $(RESULTS) --workers 2 --quiet || { echo "FAILED: $$f"; status=1; }; \
	done; \
	$(BIN)/vsexp report --all --results $(RESULTS) || status=1; \
	echo "The chapter's figures: file://$(CURDIR)/$(RESULTS)/index.html"; \
	exit $$status

## studies: run every exercise study (resuming what is stored), then rebuild the report;
## like figures, the page is built even if one study fails, and the exit code then says so
studies: $(STAMP)
	@status=0; \
	for f in experiments/exercises/*.toml; do \
		$(BIN)/vsexp run "$$f" --results $(RESULTS) --workers 2 --quiet || { echo "FAILED: $$f"; status=1; }; \
	done; \
	$(BIN)/vsexp report --all --results $(RESULTS) || status=1; \
	echo "The studies: file://$(CURDIR)/$(RESULTS)/index.html"; \
	exit $$status

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
