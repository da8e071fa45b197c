"""`vsexp report`: draw figures from stored results and write the HTML page.

A thin click command: parse, call `vsexp.report.render` and `page.write`, print. It is attached
to the main group in `vsexp/cli.py` with `main.add_command(report)`.
"""

from __future__ import annotations

from pathlib import Path

import click

from vsexp.commands.options import RESULTS_OPTION
from vsexp.common.errors import VsexpError

EPILOG = """\b
Examples:
  vsexp report --all                 every figure, then results/index.html
  vsexp report 15.5 fig15_8          two figures
  vsexp report 15.7 --format svg     all six panels of Fig. 15.7 as SVG
  vsexp report my_sweep              the figures of any stored experiment
  vsexp report my_a my_b --index     their figures, and a page that starts with them
  vsexp report my_sweep --episode "controller.gain=0.1,rep=0"
  vsexp report my_sweep --where "status = 'max_iter'"   the chapter's panels per episode
"""


@click.command("report", epilog=EPILOG)
@click.argument("names", nargs=-1)
@click.option("--all", "all_", is_flag=True, help="Draw every registered figure.")
@click.option("--format", "fmt", type=click.Choice(["png", "svg", "pdf"]), default="png",
              show_default=True, help="File format of the figures.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for the figures  [default: RESULTS/figures]")
@RESULTS_OPTION
@click.option("--index/--no-index", default=None,
              help="Write RESULTS/index.html  [default: with --all]")
@click.option("--list", "list_", is_flag=True, help="List the figures and what they need.")
@click.option("--episode", "episodes", multiple=True, metavar="ID",
              help="Draw the chapter's panels for this episode of the named experiment.")
@click.option("--where", metavar="SQL", default=None,
              help="Draw the chapter's panels for the episodes satisfying this SQL condition.")
def report(names: tuple[str, ...], all_: bool, fmt: str, out: Path | None, results: Path,
           index: bool | None, list_: bool, episodes: tuple[str, ...], where: str | None) -> None:
    """Draw figures NAME... (fig15_5, 15.5, 15.7 for all its panels, or a stored experiment's
    name for its figures: its [report] table, else chosen from its sweep) from stored results.

    Figures are drawn only from what `vsexp run` stored; a figure whose experiment is missing
    or incomplete is reported with the command that produces it, and the exit code is 2
    (with --all, chapter figures whose experiments are not stored at all are skipped, with a
    note). Writing the page re-checks every stored experiment's expectations: the page and the
    terminal say how many hold, and the exit code is 1 if any fails. The page starts with the
    experiments named here.
    """
    from vsexp.report import page, registry
    from vsexp.report.render import (
        Rendered,
        render,
        render_experiment,
        split_names,
        unstored_figures,
    )

    if list_:
        for n in registry.names():
            click.echo(f"{n:10s} {', '.join(registry.REGISTRY[n].needs)}")
        return
    if not names and not all_:
        raise click.UsageError("name at least one figure, or use --all (see --list)")
    if episodes or where:  # the chapter's panels for chosen episodes of one experiment
        if all_ or len(names) != 1:
            raise VsexpError("--episode and --where need exactly one experiment name")
        chosen, experiments = [], list(names)
    else:
        chosen, experiments = split_names(list(names), all_, results)
    if out is None:  # the results folder's own: never a link out of it
        from vsexp.report.files import no_link_folder

        out = no_link_folder(results / "figures")
    skipped = unstored_figures(chosen, results) if all_ else []
    chosen = [f for f in chosen if f not in skipped]
    done = render(chosen, out, fmt, results) if chosen else Rendered()
    if skipped:
        done.notes.append(f"{len(skipped)} chapter figures not drawn: their experiments are not "
                          f"stored in {results}/ (`make figures` runs them)")
    for name in experiments:
        try:
            one = render_experiment(name, out, fmt, results, episodes, where)
        except VsexpError as e:
            if len(experiments) == 1 and not chosen:
                raise
            one = Rendered(failed={name: str(e)})
        done.written += one.written
        done.failed.update(one.failed)
        done.notes += one.notes
    for path in done.written:
        click.echo(f"wrote {path}")
    for note in done.notes:
        click.echo(note)
    built = None
    if index if index is not None else all_:
        built = page.write(results, out, fmt, first=tuple(names))
        click.echo(f"wrote {built.path}")
        click.echo(f"{built.held} of {built.total} expectations on the page hold"
                   + (f"; failed in {', '.join(built.failing)}" if built.failing else ""))
    if done.failed:
        by_reason: dict[str, list[str]] = {}
        for n, why in done.failed.items():
            by_reason.setdefault(why, []).append(n)
        lines = [f"  {', '.join(ns)}: {why}" for why, ns in by_reason.items()]
        total = len(done.written) + len(done.failed)
        raise VsexpError(f"{len(done.failed)} of {total} figures not drawn:\n"
                         + "\n".join(lines))
    if built is not None and built.failing:
        raise SystemExit(1)
