"""The command line's shared options and arguments: every command of `vsexp.cli` and each
command plugin of this package (`report`, `plot`) takes them from here, so a plugin never
imports the program's module."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


class ResultsPath(click.Path):
    """A results folder: an empty value (an unset variable) is refused, not read as the current
    folder."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, str) and not value.strip():
            self.fail("must not be empty (use '.' for the current folder)", param, ctx)
        return super().convert(value, param, ctx)


RESULTS_OPTION = click.option(
    "--results", type=ResultsPath(file_okay=False, path_type=Path), default=Path("results"),
    show_default=True, help="The result database (one folder per experiment).")
EXPERIMENT_ARGUMENT = click.argument(  # checked by the spec: a missing file is one line, exit 2
    "experiment", type=click.Path(path_type=Path))
MAX_TRACE_OPTION = click.option(
    "--max-trace-gb", type=click.FloatRange(min=0), default=50.0, show_default=True,
    help="Refuse a run whose stored traces could exceed this many GB.")
SET_OPTION = click.option("--set", "overrides", metavar="KEY=VALUE", multiple=True,
                          help="Override one experiment setting (repeatable).")
LIMIT_OPTION = click.option("--limit", type=click.IntRange(min=1), default=None,
                            help="Only N episodes, spread evenly over the sweep (deterministic).")
CHUNK_SIZE_OPTION = click.option("--chunk-size", type=click.IntRange(min=1), default=None,
                                 help="Episodes per engine batch  [default: as stored, else equal "
                                 "chunks of at most 8192, bounded by memory]")
