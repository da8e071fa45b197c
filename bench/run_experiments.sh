#!/bin/sh
# Run every chapter, smoke and exercise experiment of a source tree into one results folder, for
# bench/compare_results.py: the tree's own code is imported (PYTHONPATH), with this checkout's
# .venv for the packages, so an old tree (`git archive REV | tar -x -C DIR`) runs as it was.
#   bench/run_experiments.sh TREE RESULTS [vsexp run options...]
# An experiment whose [expect] table fails still stores its runs (exit code 1); any other
# failure is reported at the end and makes the exit code 1.
set -u
tree=$(cd "$1" && pwd); results=$(mkdir -p "$2" && cd "$2" && pwd); shift 2
python=$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python
status=0
for f in "$tree"/experiments/chapter/*.toml "$tree"/experiments/smoke/*.toml \
         "$tree"/experiments/exercises/*.toml; do
    (cd "$tree" && PYTHONPATH="$tree" "$python" -m vsexp.cli run "$f" --results "$results" \
        --workers 2 --quiet "$@")
    code=$?
    if [ "$code" -gt 1 ]; then echo "FAILED ($code): $f"; status=1; fi
done
exit $status
