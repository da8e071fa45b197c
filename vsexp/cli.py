"""The `vsexp` command line: thin click commands that parse, call the library and print.

Exit codes: 0 success; 1 a run or a check found failures (chunks in error, expectations not met);
2 bad input (a `VsexpError`: printed as one line, no traceback); 130 interrupted (Ctrl-C, at any
moment from the start of the command to its exit: one line, no traceback).
"""

from __future__ import annotations

from vsexp.run import interrupts  # first: Ctrl-C while the rest imports is one line, exit 130

# isort: split
import contextlib
import json
import os
import re
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from vsexp.commands.options import (
    CHUNK_SIZE_OPTION,
    EXPERIMENT_ARGUMENT,
    LIMIT_OPTION,
    MAX_TRACE_OPTION,
    RESULTS_OPTION,
    SET_OPTION,
)
from vsexp.common.errors import VsexpError
from vsexp.common.values import counted

if TYPE_CHECKING:
    from vsexp.store.manifest import Manifest

# Commands defined in other modules, loaded only when named (the report imports matplotlib):
# name -> (module, attribute, file that must exist for the command to be offered).
_COMMANDS = Path(__file__).parent / "commands"
_PLUGINS = {"report": ("vsexp.commands.report", "report", _COMMANDS / "report.py"),
            "plot": ("vsexp.commands.plot", "plot", _COMMANDS / "plot.py"),
            "keys": ("vsexp.commands.keys", "keys", _COMMANDS / "keys.py")}


def _exit_status(code: Any) -> int:
    """The process exit status of a SystemExit's code (a text is printed, and means 1)."""
    if code is None or isinstance(code, int):
        return int(code or 0)
    click.echo(str(code), err=True)
    return 1


class _TerminalText:
    """A text stream that passes on what is written with its control characters removed
    (`_printable`, newlines and tabs kept): every command's output goes through one, so text
    quoted from an untrusted file or store (a description, a message, a name) never reaches
    the terminal as an escape sequence. vsexp's own progress line is the one exception: a write
    may begin with a carriage return and end with erase-to-end-of-line (`run.progress`)."""

    _OWN_START, _OWN_END = "\r", "\x1b[K"

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        start = self._OWN_START if text.startswith(self._OWN_START) else ""
        end = self._OWN_END if text.endswith(self._OWN_END) else ""
        inner = text[len(start):len(text) - len(end)]
        self._stream.write(start + _printable(inner, lines=True) + end)
        return len(text)

    def __getattr__(self, name: str) -> Any:  # flush, isatty, fileno, encoding, ...
        if name == "buffer":  # bytes would bypass the filter: none are written
            raise AttributeError(name)
        return getattr(self._stream, name)


@contextlib.contextmanager
def _terminal_safe() -> Any:
    """sys.stdout and sys.stderr as `_TerminalText` for the duration."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _TerminalText(sys.stdout), _TerminalText(sys.stderr)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


class _Main(click.Group):
    """The command group: the one place all output passes through (`_terminal_safe`), the one
    place that turns a `VsexpError` (or an OSError from the file
    system) into a one-line message and exit 2, and Ctrl-C into one line and exit 130; and the
    loader of commands kept in other modules (`_PLUGINS`)."""

    def main(self, args: Any = None, *rest: Any, **kwargs: Any) -> Any:
        """As click's, and, when this is the program itself (`interrupts.is_program`, arguments
        from the command line), the owner of SIGINT from here to the end: a Ctrl-C at any moment
        gives one line and exit 130, never click's `Aborted!`, a traceback, or death by the
        signal while Python shuts down (the process exits as soon as the command is done)."""
        run = super().main
        if (args is not None or not interrupts.is_program()
                or threading.current_thread() is not threading.main_thread()):
            return run(args, *rest, **kwargs)
        signal.signal(signal.SIGINT, interrupts.interrupt_once)
        try:
            run(args, *rest, **kwargs)
            status = 0
        except SystemExit as e:
            status = _exit_status(e.code)
        signal.signal(signal.SIGINT, interrupts.interrupted_now)
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing more to say
                stream.flush()
        os._exit(status)

    def invoke(self, ctx: click.Context) -> Any:
        with _terminal_safe():
            return self._invoke(ctx)

    def _invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            ctx.exit(130)
        except VsexpError as e:  # its message may quote stored text
            click.echo(f"error: {_printable(e, lines=True)}", err=True)
            ctx.exit(2)
        except BrokenPipeError:  # `vsexp ... | head`: the reader left; stop quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            ctx.exit(1)
        except OSError as e:  # a results folder that cannot be written, a full disk
            where = f"{e.filename}: " if e.filename else ""
            click.echo(f"error: {where}{e.strerror or e}", err=True)
            ctx.exit(2)

    def list_commands(self, ctx: click.Context) -> list[str]:
        extra = [n for n, (_, _, f) in _PLUGINS.items() if f.exists()]
        return sorted({*super().list_commands(ctx), *extra})

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        cmd = super().get_command(ctx, name)
        if cmd is None and name in _PLUGINS and _PLUGINS[name][2].exists():
            import importlib

            module, attr, _ = _PLUGINS[name]
            cmd = getattr(importlib.import_module(module), attr)
            self.add_command(cmd, name)
        return cmd


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"]},
             epilog="""\b
Examples:
  vsexp plan experiments/smoke/ibvs_nominal.toml
  vsexp run experiments/smoke/ibvs_nominal.toml --workers 2
  vsexp ls
  vsexp show smoke_ibvs_nominal
  vsexp query "SELECT experiment, status, count(*) FROM runs GROUP BY ALL"
  vsexp keys controller.

\b
Conventions (`vsexp keys` lists every setting; `vsexp plan FILE` shows each with its meaning):
  units       metres, radians, pixels; one step is one unit of time
  poses       initial.pose is the camera, world-from-camera (T_w_c); target.pose is
              the goal, world-from-goal (T_w_g)
  desired     desired.pose is the goal seen from the desired camera (Cd_T_G), not a
              camera pose: the default SE3(0,0,1) puts the goal 1 m ahead, while
              SE3(0,0,-1) puts it behind the camera
  eterm       in the units of the law's error: point IBVS, pixels (the norm of the
              measured, noisy error: keep it above the noise floor sigma*chi_m,
              `vsexp plan` warns); PBVS, the norm of the remaining-motion twist
              (m and rad), not pixels
  perturb     [sweep.random] key = {perturb = POSE, translation = t, rotation = r}:
              the origin moves by an offset uniform in the ball of radius t (m, world
              frame), then the pose turns about its own origin by an angle uniform in
              [0, r] (rad) about an axis uniform on the sphere
  fov         controller.fov = "ignore" (the default) lets an episode start and run
              with target points outside the image; "fail" ends it as left_image;
              `vsexp plan` counts such starts
  unread      a setting no episode reads (controller.jacobian with pbvs, photometric.*
              with points) is refused, even at its default value
""")
@click.version_option(package_name="vsexp")
def main() -> None:
    """Visual-servo experiments: run TOML sweeps in parallel into a Parquet result database."""


def _load(experiment: Path, overrides: tuple[str, ...]) -> Any:
    from vsexp.config.spec import load_experiment

    return load_experiment(experiment, list(overrides))


def _expectations(expect: Any, runs: Any, source: str, scopes: Any = None) -> bool:
    """Check `expect` against `runs`, print the outcome after the line naming its `source` (the
    file the [expect] table was read from), each across field's scope under its expectation
    (`scopes(outcomes)`: `run.across.judge`); True if every expectation holds at the study's
    own settings (a scope is not a verdict)."""
    from vsexp.config.expect import check, format_outcomes

    if not len(expect):
        return True
    outcomes = check(expect, runs)
    judged = scopes(outcomes) if scopes is not None else []
    text = _printable(f"expectations of {source}:\n{format_outcomes(outcomes, judged)}",
                      lines=True)
    if text:
        click.echo(text)
    return all(o.ok for o in outcomes)


# --- run ------------------------------------------------------------------------------------------

RUN_GC_THRESHOLDS = (50_000, 20, 20)
"""The collector's thresholds in `vsexp run` (Python's defaults: 700, 10, 10)."""


@main.command(epilog="""\b
Examples:
  vsexp run experiments/smoke/ibvs_depth.toml
  vsexp run sweep.toml --workers 8 --set controller.gain=0.1 --set noise.sigma=0.5
  vsexp run sweep.toml --limit 20 --quiet          a quick deterministic subset
  vsexp run sweep.toml --executor dask --scheduler tcp://10.0.0.5:8786
  vsexp run sweep.toml --force                     discard stored results, start afresh

Running again resumes: chunks already stored are skipped, failed ones rerun.
""")
@EXPERIMENT_ARGUMENT
@click.option("--workers", "-w", type=click.IntRange(min=1), default=None,
              help="Worker processes  [default: the CPUs available; none for a run with "
                   "little to compute, which runs in this process]")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local",
              show_default=True, help="Local process pool, or Dask distributed.")
@click.option("--scheduler", metavar="ADDRESS", default=None,
              help="Dask scheduler to connect to (implies --executor dask); without it a "
                   "LocalCluster is started.")
@SET_OPTION
@RESULTS_OPTION
@LIMIT_OPTION
@CHUNK_SIZE_OPTION
@click.option("--force", is_flag=True, help="Discard stored results of this experiment first.")
@click.option("--chunk-timeout", type=click.FloatRange(min=0, min_open=True, max=1e9),
              default=None, metavar="SECONDS",
              help="Mark a chunk `error` when its worker is still busy after SECONDS (stopped or "
                   "hung) and go on: a local worker is killed and replaced, a Dask task "
                   "cancelled  [default: the chunk's episodes x its niter x 5 ms (more for "
                   "many features), at least 300 s]")
@click.option("--quiet", "-q", is_flag=True, help="No progress display.")
@MAX_TRACE_OPTION
def run(experiment: Path, workers: int | None, executor: str, scheduler: str | None,
        overrides: tuple[str, ...], results: Path, limit: int | None, chunk_size: int | None,
        force: bool, chunk_timeout: float | None, quiet: bool, max_trace_gb: float) -> None:
    """Run EXPERIMENT (a TOML file), store its results, then check its [expect] table.

    The variations its [expect] entries ask for (`across`) run after it, each stored as an
    experiment of its own (resumed like any run; --force discards them too), and each such
    entry's verdict line is followed by its scope.

    --workers is at most 4 x the CPUs available, and no more workers start than there are
    chunks to run. Without --workers and --chunk-timeout, a run with little to compute (a
    generous bound on its time of at most 30 s) runs in this process, starting no worker.
    Ctrl-C stops the run (exit 130): what finished is stored, the manifest says `interrupted`,
    and running again resumes.
    """
    if scheduler:
        executor = "dask"
    import gc

    # the start-up makes about a million objects that live as long as the process (numpy, pandas,
    # numba's registries): the default thresholds walk them again and again, finding nothing
    # (a tenth of a small run's time); cycles are rare here, so collect far less often
    thresholds = gc.get_threshold()
    gc.set_threshold(*RUN_GC_THRESHOLDS)
    if "numpy" not in sys.modules:  # a chunk run in this process computes as in a worker
        from vsexp.run.threads import single_threaded

        single_threaded()
    try:
        # workers certain (else the run chooses: `runner.runs_here`): their fork server starts
        # now, and its imports overlap this process's own
        if executor == "local" and (workers or chunk_timeout):
            from vsexp.run.pool import warm_up

            warm_up()
        from vsexp.run import runner
        from vsexp.run.progress import Progress

        exp = _load(experiment, overrides)
        if hasattr(exp, "analysis"):  # a camera-model analysis: one table, in this process
            from vsexp.run.study import run_command

            sys.exit(run_command(exp, results, limit, force, executor, scheduler, chunk_size,
                                 chunk_timeout, click.echo))
        res = runner.run(exp, results, chunk_size=chunk_size, limit=limit,
                         workers=workers, executor=executor, scheduler=scheduler,
                         force=force, progress=Progress(quiet=quiet), say=click.echo,
                         chunk_timeout=chunk_timeout, max_trace_gb=max_trace_gb)
        click.echo(f"{exp.name}: {counted(res.ran, 'episode')} run, {res.skipped} already "
                   f"stored, {counted(len(res.failed), 'chunk')} failed, {res.seconds:.1f} s, "
                   f"{res.steps:,} "
                   f"episode-steps ({_per_second(res.steps_per_s)} episode-steps/s) -> "
                   f"{res.store.root}")
        for cid, msg in res.failed:
            click.echo(f"  chunk {cid}: {msg}")
        from vsexp.config.expect import expect_source

        def run_one(variation: Any) -> Any:
            return runner.run(variation, results, chunk_size=chunk_size, limit=limit,
                              workers=workers, executor=executor, scheduler=scheduler,
                              force=force, progress=Progress(quiet=quiet), say=_indented,
                              chunk_timeout=chunk_timeout, max_trace_gb=max_trace_gb)

        scopes = _variations(exp, results, run_one, force, limit)
        met = not len(exp.expect) or _expectations(exp.expect, res.store.read_runs(),
                                                   expect_source(str(exp.path), exp.overrides),
                                                   scopes)
    except KeyboardInterrupt:
        click.echo("interrupted: what finished is stored; run again to resume", err=True)
        sys.exit(130)
    finally:
        gc.set_threshold(*thresholds)
    if res.failed or not met:
        sys.exit(1)


def _per_second(rate: float) -> str:
    """A rate in three significant figures: 812, 52.3 k, 6.21 M."""
    for scale, unit in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if rate >= 0.9995 * scale:  # 999.7 is "1 k", never "1e+03"
            return f"{rate / scale:.3g}{unit}"
    return f"{rate:.3g}"


def _indented(text: str) -> None:
    """A variation's run says what it does under the line that names it."""
    click.echo(f"    {text}")


def _variations(exp: Any, results: Path, run_one: Any, force: bool, limit: int | None) -> Any:
    """Run the variations of `exp`'s across fields (`run.across.run_all`, resuming); the
    function that judges its outcomes' scopes from them, or None when it declares none."""
    from vsexp.run import across

    if not any(s.across for s in (*exp.expect.checks, *exp.expect.compares)):
        return None
    problems = across.run_all(exp, results, run_one, force=force, limit=limit, say=click.echo)
    resolved = exp.resolved()
    return lambda outcomes: across.judge(exp.expect, outcomes, exp.name, resolved, results,
                                         problems)


# --- plan -----------------------------------------------------------------------------------------


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000:
            return f"{n:.0f} {unit}"
        n /= 1000
    return f"{n:.0f} TB"


def _meaning(exp: Any, key: str, value: Any) -> str:
    """The comment `plan` writes beside a resolved line: a parameter's doc, marked '(swept:
    ...)' where the sweep sets it instead, '(not read here)' where no episode reads it, or what
    a perturb distribution draws."""
    from vsexp.config.params import PARAMS, PERTURB_DOC, reads

    if key.startswith("sweep.random.") and key.endswith(".dist") and value == "perturb":
        return PERTURB_DOC
    name = key.removeprefix("base.")
    if not key.startswith("base.") or name not in PARAMS:
        return ""
    if name in exp.sweep.swept_keys():
        return f"(swept: this base value is not used) {PARAMS[name].doc}"
    rule_keys = ("controller.law", "controller.type", *PARAMS[name].used_when,  # check_unused
                 *(c for w in PARAMS[name].used_when_by.values() for c in w))
    if not any(k in exp.sweep.swept_keys() for k in rule_keys) and not reads(name, exp.base):
        return f"(not read here) {PARAMS[name].doc}"
    return PARAMS[name].doc


@main.command(epilog="""\b
Examples:
  vsexp plan experiments/smoke/ibvs_depth.toml
  vsexp plan sweep.toml --set noise.sigma=1 --limit 100

Each resolved setting is followed by its meaning; warnings say where eterm is below the
noise floor (point IBVS) and how many episodes start with target points outside the image.
""")
@EXPERIMENT_ARGUMENT
@SET_OPTION
@RESULTS_OPTION
@LIMIT_OPTION
@CHUNK_SIZE_OPTION
@MAX_TRACE_OPTION
def plan(experiment: Path, overrides: tuple[str, ...], results: Path, limit: int | None,
         chunk_size: int | None, max_trace_gb: float) -> None:
    """Show what `vsexp run EXPERIMENT` would do, without running anything."""
    from vsexp.config.advice import advise
    from vsexp.config.sweep import part_notes
    from vsexp.run import runner

    exp = _load(experiment, overrides)
    if hasattr(exp, "analysis"):  # a camera-model analysis: its settings and rows
        from vsexp.run.study import plan_text

        click.echo(_printable(plan_text(exp, limit), lines=True))
        return
    p = runner.make_plan(exp, results, chunk_size, limit, max_trace_gb)
    click.echo(f"experiment {exp.name}: {' '.join(str(exp.description or '').split())}")
    click.echo(f"file {exp.path}  spec hash {exp.spec_hash[:16]}")
    click.echo("resolved:")
    lines = [(f"  {k} = {json.dumps(v, default=str)}", _meaning(exp, k, v))
             for k, v in _flatten(exp.resolved()).items()]
    width = max(len(text) for text, doc in lines if doc)
    for text, doc in lines:
        click.echo(f"{text.ljust(width)}  # {doc}" if doc else text)
    for k in p.swept:
        click.echo(f"swept {k}: {p.n_values(k)} values")
    for note in part_notes(exp.sweep):
        click.echo(f"note: {note}")
    click.echo(f"episodes {len(p.episodes)}" + (f" (of {p.total_episodes}, --limit {limit})"
                                                 if len(p.episodes) < p.total_episodes else ""))
    click.echo(f"groups {p.groups}, chunks {len(p.chunks)} of at most {p.chunk_size} episodes")
    if p.conflict:
        why = _printable(p.conflict)  # it quotes the stored manifest
        click.echo(f"stored results cannot be resumed: {why} (run would need --force)")
    else:
        click.echo(f"stored {len(p.stored)} of {len(p.chunks)} chunks, failed {len(p.failed)}")
        for cid in sorted(p.failed):
            click.echo(f"  failed {cid}: {_printable(p.manifest.chunks[cid].message)}")
        click.echo(f"run would do: {runner.describe(p)}")
    runs_b, traces_b = runner.estimate_bytes(p)
    click.echo(f"output about {_size(runs_b)} of runs"
               + (f", at most {_size(traces_b)} of traces" if traces_b else ", no traces"))
    largest = max((c.size for c in p.chunks), default=0)
    click.echo(f"worker memory at most {runner.worker_peak_bytes(p) / 2**20:,.0f} MiB (its "
               f"largest chunk, {largest} episodes; the limit is "
               f"{runner.MAX_WORKER_BYTES / 2**30:g} GiB)")
    for warning in advise(exp, p.episodes):
        click.echo(f"warning: {warning}")
    _plan_variations(exp, results, chunk_size, limit, max_trace_gb)


def _plan_variations(exp: Any, results: Path, chunk_size: int | None, limit: int | None,
                     max_trace_gb: float) -> None:
    """`plan`'s lines on the variations of `exp`'s across fields: their episodes and chunks
    (each planned as the runner plans it, so refused by the same limits), and what is stored."""
    from vsexp.run import across, runner

    planned = across.plan(exp)
    if not planned:
        return
    lines, episodes, todo = [], 0, 0
    for v in planned:
        try:
            if v.problem:
                raise VsexpError(v.problem)
            p = runner.make_plan(v.experiment, results, chunk_size, limit, max_trace_gb)
        except VsexpError as e:
            lines.append(f"  {v.name}: refused, not run: {_printable(e)}")
            continue
        episodes += len(p.episodes)
        todo += sum(c.size for c in p.todo()) if not p.conflict else len(p.episodes)
        state = (f"stored results cannot be resumed: {_printable(p.conflict)}" if p.conflict
                 else f"stored {len(p.stored)} of {len(p.chunks)} chunks")
        lines.append(f"  {v.name}: {v.variation.label()}, {len(p.episodes)} episodes in "
                     f"{counted(len(p.chunks), 'chunk')}, {state}")
    click.echo(f"across: {len(planned)} variation{'s' if len(planned) != 1 else ''}, "
               f"{episodes} episodes ({todo} to run)")
    for line in lines:
        click.echo(line)


# --- ls, show, check ------------------------------------------------------------------------------

_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def _printable(text: object, lines: bool = False) -> str:
    """Stored text made safe for a terminal: control characters (escape sequences, carriage
    returns, bell, bidirectional overrides) removed; on one line unless `lines`."""
    s = str(text)
    if not lines:
        s = s.replace("\t", " ").replace("\n", " ")
    return _CONTROL.sub("", s)


def _state(name: str, manifest: Manifest, results: Path) -> str:
    from vsexp.store import store

    holder = store.Store(results, name).lock().holder()
    if holder is not None:
        return f"running (pid {holder['pid']})" if holder else "running"
    state = _printable(manifest.state)
    state = "interrupted" if state == "running" else state  # its run died without finishing
    limit = manifest.limit
    if limit is not None:  # a --limit subset: say so, it is not the whole sweep
        state += f" (--limit {limit} of {manifest.total_episodes or '?'})"
    return state


def _require_database(results: Path) -> None:
    """A results folder that does not exist is a typo more often than an empty database."""
    if not results.is_dir():
        raise VsexpError(f"{results}: no result database here (no such folder); `vsexp run` "
                         "creates it, or pass --results DIR")


@main.command("ls", epilog="""\b
Example:
  vsexp ls --results results
""")
@RESULTS_OPTION
def ls(results: Path) -> None:
    """List stored experiments: episodes stored, chunks by state, and the run state."""
    from vsexp.store import store

    _require_database(results)
    found = store.scan(results)
    if not found:
        click.echo(f"no experiments in {results}/")
        return
    rows = []
    problems = [p for _, _, p in found if p is not None]
    for name, m, _ in found:
        try:  # every recorded part is the one recorded (its footer: chunk id, rows, schema)
            for kind in store.KINDS:
                if m is not None:
                    store.Store(results, name).parts(kind, m)
        except VsexpError as e:
            problems.append(str(e))
            m = None
        if m is None:
            rows.append((_printable(name), "?", "?", "damaged", ""))
            continue
        chunks = m.chunks.values()
        from vsexp.store.manifest import ChunkState

        done = sum(c.episodes for c in chunks if c.state is ChunkState.DONE)
        n_err = sum(1 for c in chunks if c.state is ChunkState.ERROR)
        rows.append((name, f"{done}/{m.episodes}",
                     f"{len(chunks)}" + (f" ({n_err} failed)" if n_err else ""),
                     _state(name, m, results), _printable(m.ended or "")))
    header = ("experiment", "episodes", "chunks", "state", "ended")
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, *rows]:
        click.echo("  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=True)).rstrip())
    for p in problems:  # a damaged store: one line each, naming the file, and exit 2
        click.echo(f"error: {_printable(p)}", err=True)
    if problems:
        sys.exit(2)


def _manifest(name: str, results: Path) -> Manifest:
    """The manifest of stored experiment NAME (one line, with a did-you-mean, if none)."""
    from vsexp.store import store

    manifest = store.Store(results, name).read_manifest()
    if manifest is None:
        import difflib

        names = [n for n, _ in store.list_experiments(results)] if results.is_dir() else []
        close = difflib.get_close_matches(name, names, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else " (see `vsexp ls`)"
        raise VsexpError(f"no experiment {name!r} in {results}/{hint}")
    return manifest


@main.command(epilog="""\b
Examples:
  vsexp show smoke_ibvs_depth
  vsexp show smoke_ibvs_depth --by controller.depth
""")
@click.argument("name")
@RESULTS_OPTION
@click.option("--by", multiple=True, metavar="COLUMN",
              help="Group the summary by these columns  [default: the parameters swept over "
                   "a finite set of values]")
def show(name: str, results: Path, by: tuple[str, ...]) -> None:
    """Show stored experiment NAME and a summary table per setting of its swept parameters."""
    from vsexp.store.store import Store
    from vsexp.store.summary import group_columns, summary_columns, table_text

    m = _manifest(name, results)
    if m.analysis:  # a camera-model analysis: its summary and its sentences
        from vsexp.run.study import show_text

        if by:
            raise VsexpError(f"--by: {name} is an analysis table, shown whole; use vsexp query "
                             "to group it")
        runs = Store(results, name).read_runs(m)
        click.echo(_printable(f"analysis {name} ({m.analysis}): {m.description}"))
        click.echo(_printable(show_text(m, runs.to_pandas()), lines=True))
        return
    names = Store(results, name).run_columns(m)
    unknown = [c for c in by if c not in names]
    if unknown:
        raise VsexpError(f"--by {unknown[0]!r}: no such column (columns: "
                         f"{', '.join(map(str, names))})")
    keys = list(by) if by else m.group_keys
    runs = Store(results, name).scan_runs(m)  # each column read when the summary reads it
    description = " ".join(_printable(m.description or "").split())
    click.echo(f"experiment {name}: {description}")
    git = m.git or {}
    click.echo(_printable(
        f"file {m.experiment_file}  spec hash {str(m.spec_hash)[:16]}  "
        f"vsexp {m.vsexp_version}  engine {m.engine_version}  "
        f"git {str(git.get('commit'))[:10]}{' (dirty)' if git.get('dirty') else ''}"))
    if m.overrides:
        click.echo(_printable("run with " + " ".join(f"--set {x}" for x in m.overrides)))
    click.echo(f"state {_state(name, m, results)}  started {_printable(m.started)}  "
               f"ended {_printable(m.ended)}  episodes {len(runs)}/{m.episodes}")
    if runs.empty:
        click.echo("no episodes stored yet")
        return
    cols = list(by) if by else group_columns(runs, keys)
    click.echo(_printable(table_text(summary_columns(runs, cols)), lines=True))


@main.command(epilog="""\b
Example:
  vsexp check smoke_ibvs_nominal      exit 1 if an expectation fails
""")
@click.argument("name")
@RESULTS_OPTION
def check(name: str, results: Path) -> None:
    """Check the [expect] table of stored experiment NAME against its stored results: the table
    its manifest records, as the last `vsexp run` of it read it (from its file and --set), the
    one source `run`, `check` and the page judge by. A file edited since is named (`vsexp run`
    records its [expect] without computing anything again). The variations its across fields
    ask for that are not stored complete are run first (from the experiment the manifest
    records, as `vsexp run` runs them), and each such verdict is followed by its scope."""
    from vsexp.config.expect import edited_since, expect_source, from_resolved
    from vsexp.store.store import Store

    m = _manifest(name, results)
    manifest_path = Store(results, name).manifest_path
    expect = from_resolved(m.expect, str(manifest_path))
    edited = edited_since(m)
    if edited:
        click.echo(_printable(f"note: {edited} has changed since the last run of {name}; this "
                              f"checks the [expect] that run recorded: `vsexp run {edited}` "
                              "records the file's (nothing is computed again when only "
                              "[expect], the description or [report] changed)"))
    Store(results, name).parts("runs", m)  # the recorded parts, checked (their footers)
    if not len(expect):
        from vsexp.config.expect.across import is_variation

        varied = m.extra.get("across") if is_variation(m) else None
        click.echo(f"{name}: no [expect] table" + (
            f" (a variation of {_printable(varied.get('base'))}, judged by `vsexp check "
            f"{_printable(varied.get('base'))}`)" if varied else ""))
        return
    runs = Store(results, name).scan_runs(m)  # a column read when an expectation needs it
    if not m.complete:
        click.echo(f"note: {name} is {_state(name, m, results)}; checking the {len(runs)} "
                   "episodes stored")
    source = f"{expect_source(m.experiment_file, m.overrides)} (recorded in " \
        f"{manifest_path} by its last run)"
    if not _expectations(expect, runs, source, _stored_variations(name, m, expect, results)):
        sys.exit(1)


def _stored_variations(name: str, m: Manifest, expect: Any, results: Path) -> Any:
    """For `vsexp check`: run the variations of a stored experiment's across fields that are
    not stored complete (from the experiment its manifest records), as `vsexp run` does; the
    function that judges the scopes, or None when it declares none."""
    if not any(s.across for s in (*expect.checks, *expect.compares)):
        return None  # before the imports: a check without across stays as light as it was
    from vsexp.config.spec import load_experiment
    from vsexp.run import across, runner
    from vsexp.run.progress import Progress

    resolved = m.resolved or {}
    try:
        exp = load_experiment(Path(m.experiment_file or f"{name}.toml"), m.overrides or [],
                              text=m.experiment_text or "")
    except VsexpError as e:  # a vsexp that reads the stored file differently: none can run
        why = f"the stored experiment no longer loads: {e}"
        found = across.ac.distinct(across.ac.variations(
            expect, lambda k: across.ac.own_value(k, resolved)))
        problems = {v.name(name): why for v in found}
    else:
        def run_one(variation: Any) -> Any:
            return runner.run(variation, results, limit=m.limit, workers=None,
                              progress=Progress(), say=_indented)

        problems = across.run_all(exp, results, run_one, limit=m.limit, say=click.echo)
    return lambda outcomes: across.judge(expect, outcomes, name, resolved, results, problems)


# --- query ----------------------------------------------------------------------------------------


def _pose_parts(texts: list[Any]) -> Any:
    """(n, 6) parts of stored pose texts, decomposed as plots decompose them."""
    import pandas as pd

    from vsexp.report.data import pose_parts

    return pose_parts(pd.Series(texts, dtype=object))


@main.command(epilog="""\b
Views: runs (one row per episode) and traces (one row per recorded step), both
with an `experiment` column; quote dotted parameter names: "controller.depth".
As in plots, runs has each pose setting's parts ("initial.pose.yaw"), and traces
each episode's swept settings and pose parts beside its steps (no join needed).
Examples:
  vsexp query "SELECT experiment, status, count(*) AS n FROM runs GROUP BY ALL"
  vsexp query "SELECT \\"controller.depth\\", median(steps) FROM runs GROUP BY 1" --format csv
  vsexp query "SELECT step, enorm FROM traces WHERE experiment = 'ch15_ibvs'
               AND episode_id = 'rep=0' ORDER BY step"

The views hold exactly what each manifest records. DuckDB may read nothing else and write
nothing: no COPY ... TO, read_text, ATTACH or extensions, unless --unsafe.
""")
@click.argument("sql")
@RESULTS_OPTION
@click.option("--format", "fmt", type=click.Choice(["table", "csv", "json"]), default="table",
              show_default=True, help="Output format.")
@click.option("--unsafe", is_flag=True,
              help="The full DuckDB engine: it may then read and write any file you can.")
@click.option("--timeout", type=click.FloatRange(min=0, min_open=True), default=300.0,
              show_default=True, metavar="SECONDS", help="Stop the query after SECONDS.")
@click.option("--memory-gb", type=click.FloatRange(min=0.01), default=2.0, show_default=True,
              metavar="GB",
              help="The memory the query may hold (DuckDB's memory_limit); beyond it, it fails.")
def query(sql: str, results: Path, fmt: str, unsafe: bool, timeout: float,
          memory_gb: float) -> None:
    """Run SQL over the runs and traces of every stored experiment (DuckDB, in place).

    Ctrl-C stops a running query at once (exit 130); so do --timeout and --memory-gb (exit 2).
    """
    from vsexp.config.plotspec import POSE_PARTS, pose_keys
    from vsexp.store.query import PoseParts
    from vsexp.store.query import query as run_query

    _require_database(results)
    poses = PoseParts(tuple(pose_keys()), POSE_PARTS, _pose_parts)
    df = run_query(sql, results, unsafe=unsafe, timeout=timeout, memory_gb=memory_gb,
                   poses=poses)
    if fmt == "csv":
        click.echo(df.to_csv(index=False), nl=False)
    elif fmt == "json":
        click.echo(df.to_json(orient="records", default_handler=str))
    else:
        click.echo(df.to_string(index=False) if len(df.columns) else "(no columns)")


if __name__ == "__main__":
    main()
