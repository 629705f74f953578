"""The ``conncbf`` command line (Typer). It parses and delegates; the work lives in ``conncbf``."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

import typer
from rich.console import Console
from rich.table import Table

from conncbf.errors import ConnCBFError

from .errors import USER_ERRORS, one_line

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

#: -h wherever --help works (subcommands inherit the context's help option names)
HELP = {"help_option_names": ["-h", "--help"]}
PDF_HELP = ("figures.pdf: by default built when latexmk or pdflatex is on PATH (else a note); "
            "--pdf requires it (an error when it cannot be built); --no-pdf skips it.")

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    context_settings=HELP,
    help="Connectivity maintenance with Control Barrier Functions: run, sweep, catalog and report experiments.",
)
runs_app = typer.Typer(no_args_is_help=True, context_settings=HELP,
                       help="The run catalog: list, show and compare stored runs.")
app.add_typer(runs_app, name="runs")
console = Console(stderr=True)
# tables are data: do not squeeze them to 80 columns when stdout is a pipe or a file
out = Console() if sys.stdout.isatty() else Console(width=200)
PASS = {"allow_extra_args": True, "ignore_unknown_options": True}


def fail(msg: str, code: int = 1) -> NoReturn:
    console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


#: Hydra's own flags that print something instead of running (``--cfg job``, ``--info``, ...)
HYDRA_INFO_FLAGS = ("--cfg", "-c", "--info", "-i", "--hydra-help", "--shell-completion", "-sc")


def _hydra_info(args: list[str]) -> bool:
    return any(a in HYDRA_INFO_FLAGS or a.startswith(("--cfg=", "--info=", "--shell-completion=")) for a in args)


#: Hydra flags that only modify an info flag (``--cfg job -p filter --resolve``)
HYDRA_MODIFIERS = ("-p", "--package", "--resolve")


def check_flags(cmd: str, args: list[str]) -> None:
    """Refuse, in one line, a dash argument that is neither Hydra's info flag nor its modifier
    (Hydra would answer with an override-grammar lexer error)."""
    info = _hydra_info(args)
    for a in args:
        if not a.startswith("-") or a in HYDRA_INFO_FLAGS or a in ("-m", "--multirun") \
                or a.startswith(("--cfg=", "--info=", "--shell-completion=")):
            continue
        if a in HYDRA_MODIFIERS or a.startswith("--package="):
            if not info:
                raise ConnCBFError(f"{a} goes with --cfg: e.g. conncbf {cmd} --cfg job -p filter")
            continue
        if a == "--version":
            raise ConnCBFError(f"--version is an option of conncbf, not of {cmd}: conncbf --version")
        raise ConnCBFError(f"{cmd}: unknown option {a} (arguments are Hydra overrides such as robots.n=8 "
                           f"or task=coverage; see conncbf {cmd} --help)")


def _say(line: str) -> None:
    """A line the pipeline says before it launches (``warning: ...``, ``note: ...``, the sweep's
    folder), on stderr; the text is shown as is (no markup: values hold brackets)."""
    from rich.text import Text

    t = Text(line)
    if line.startswith(("warning:", "note:")):
        t.stylize("yellow", 0, line.index(":") + 1)
    console.print(t, highlight=False, soft_wrap=True)


def _pass_to_hydra(args: list[str]) -> None:
    """Hand Hydra's own flags to Hydra unchanged (it prints and exits; nothing runs)."""
    from conncbf.pipeline.hydra_app import call_hydra

    try:
        call_hydra(args)
    except USER_ERRORS as e:
        fail(one_line(e), 2)


def _groups_help() -> str:
    """The config groups and their options, read from the packaged ``conf/`` (and experiments)."""
    from importlib.resources import files

    from conncbf.pipeline.config import config_groups

    lines = []
    for g in config_groups():
        if g == "studies":  # study presets are swept by `conncbf study NAME`, not selected per run
            continue
        for pkg in ("conncbf.conf", "conncbf.experiments"):
            try:
                opts = sorted(p.name[:-5] for p in (files(pkg) / g).iterdir() if p.name.endswith(".yaml"))
            except (FileNotFoundError, NotADirectoryError, ModuleNotFoundError):
                continue
            lines.append(f"{g}: {', '.join(opts)}")
    return "\n\n".join(lines)


RUN_HELP = f"""Run one simulation. Arguments are Hydra overrides (group=option, key=value), e.g.

conncbf run task=coverage controller=local robots.n=4 seed=3

conncbf run paper=disgregative_4 sim.T=5 filter.eps=0.2

Config groups and their options:

{_groups_help()}

Keys: conncbf run --cfg job prints the composed config (Hydra's --cfg job|hydra|all, --resolve,
--info, --hydra-help work as in any Hydra app); checks.force=true and
checks.allow_collision_start=true override the pre-run checks.
"""


@app.command(context_settings=PASS, help=RUN_HELP, short_help="Run one simulation (arguments: Hydra overrides).")
def run(ctx: typer.Context) -> None:
    from conncbf.pipeline.sweep import run_single

    overrides = list(ctx.args)
    if any(o in ("-m", "--multirun") for o in overrides):
        fail("use `conncbf sweep` for multirun", 2)
    try:
        check_flags("run", overrides)
    except ConnCBFError as e:
        fail(one_line(e), 2)
    if _hydra_info(overrides):
        return _pass_to_hydra(overrides)
    bar = _RunBar()
    try:
        m, run_dir = run_single(overrides, say=_say, progress=bar if console.is_terminal else None)
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    finally:
        bar.close()
    _print_run_line(m, run_dir)
    if m["status"] != "completed":
        raise typer.Exit(1)


def _print_run_line(m: dict, run_dir: Path) -> None:
    s = m.get("summary") or {}
    g = s.get("guarantee")
    mark = f"  — [bold red]GUARANTEE LOST[/]: {_losses(g)}" if g and g["lost"] else _fallbacks_used(g)
    if m["status"] == "completed":
        H = s.get("final_H")
        out.print(
            f"[green]completed[/] {run_dir}  steps={m['steps']}  min λ2={s['min_lambda2']:.4g}  "
            f"min d={s['min_distance']:.4g}" + (f"  final H={H:.4g}" if H is not None else "")
            + f"  wall={m['wall_s']:.2f}s" + mark,
            highlight=False, soft_wrap=True,
        )
    else:
        out.print(f"[red]{m['status']}[/] {run_dir}: {m.get('error')}" + mark, highlight=False, soft_wrap=True)


def _steps(n: int, what: str) -> str:
    return f"{n} step{'' if n == 1 else 's'} {what}"


def _losses(g: dict) -> str:
    """The step counts of a run's guarantee (manifest ``summary.guarantee``, computed once by
    :func:`conncbf.pipeline.metrics.guarantee`): each claimed part (with an estimator also its
    silent steps), relaxed steps, and solver failures and safety fallbacks where there are any
    (fallbacks: where the steps table has them)."""
    parts = []
    if g.get("steps_below_eps") is not None:  # the connectivity CBF
        parts.append(_steps(g["steps_below_eps"], "below eps") if g.get("starts_in_C")
                     else _steps(g["c_violations"], "with λ2 falling back below eps (start outside C)"))
        if g.get("silent_steps") is not None:  # an estimator: how many of them the robots missed
            parts.append(_steps(g["silent_steps"], "silent (every robot's barrier said λ2 ≥ eps)"))
        if g.get("disconnect_time") is not None:
            parts.append(f"disconnected at t={g['disconnect_time']:.4g} s")
    if g.get("edge_loss_steps") is not None:
        parts.append(_steps(g["edge_loss_steps"], "with an initial edge lost"))
    if g.get("collision_steps") is not None:
        parts.append(_steps(g["collision_steps"], "with a collision"))
    parts.append(_steps(g.get("relaxed_steps") or 0, "relaxed"))
    if g.get("solver_failures"):
        parts.append(_steps(g["solver_failures"], "with a solver failure"))
    fb = g.get("fallback")
    if fb is not None:
        n = sum(fb.values())
        parts.append(_steps(n, "with a safety fallback") + (f" ({', '.join(f'{k} {v}' for k, v in fb.items())})" if n else ""))
    return ", ".join(parts)


def _fallbacks_used(g: dict | None) -> str:
    """``  — guarantee held; N steps with a safety fallback (...)`` when a held run used any, else ""."""
    fb = (g or {}).get("fallback") or {}
    if not sum(fb.values()):
        return ""
    return f"  — guarantee held; {_steps(sum(fb.values()), 'with a safety fallback')} ({', '.join(f'{k} {v}' for k, v in fb.items())})"


def _describe(counts) -> str:
    """``done d · failed f`` (and any other final status) for the progress bar."""
    other = [f"{k} {v}" for k, v in sorted(counts.items()) if k not in ("completed", "failed") and v]
    return " · ".join([f"done {counts.get('completed', 0)}", f"failed {counts.get('failed', 0)}", *other])


class _RunBar:
    """A long run's progress bar (steps, ETA; rich, on stderr): shown once the run has gone on for
    :data:`RUN_BAR_AFTER_S` (a short run prints nothing), updated at most ten times a second."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.prog: Progress | None = None
        self.task: TaskID | None = None

    def __call__(self, k: int, total: int) -> None:
        now = time.perf_counter()
        if now - self.last < 0.1 and k < total:
            return
        self.last = now
        if self.prog is None:
            if now - self.t0 < RUN_BAR_AFTER_S:
                return
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.prog = Progress(TextColumn("[bold]run[/] steps"), BarColumn(), MofNCompleteColumn(),
                                 TimeRemainingColumn(), console=console, transient=True)
            self.prog.start()
            self.task = self.prog.add_task("", total=total)
        assert self.task is not None  # added with the bar, above
        self.prog.update(self.task, completed=k)

    def close(self) -> None:
        if self.prog is not None:
            self.prog.stop()
            self.prog = None


#: a run's progress bar appears after this many seconds
RUN_BAR_AFTER_S = 2.0


class _Bar:
    """The sweep's live progress bar (rich, on stderr), started at its first update; the
    pipeline calls it with the counts of final statuses so far (from a thread of its own)."""

    def __init__(self) -> None:
        self.prog: Progress | None = None
        self.task: TaskID | None = None

    def __call__(self, counts, total: int) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        if self.prog is None:
            self.prog = Progress(TextColumn("[bold]sweep[/]"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.description}"), TimeRemainingColumn(), console=console)
            self.prog.start()
            self.task = self.prog.add_task("", total=total)
        assert self.task is not None  # added with the bar, above
        self.prog.update(self.task, completed=sum(counts.values()), description=_describe(counts))

    def close(self) -> None:
        if self.prog is not None:
            self.prog.stop()
            self.prog = None


@app.command(context_settings=PASS, short_help="Hydra multirun over the overrides' cartesian product.")
def sweep(
    ctx: typer.Context,
    jobs: int = typer.Option(os.cpu_count() or 1, "-j", "--jobs", min=1, help="Runs at a time (one process each, at most the cores)."),
    resume: str | None = typer.Option(None, "--resume", help="Sweep id under the results root, or its path."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Live progress bar."),
) -> None:
    """Hydra multirun over the overrides' cartesian product, e.g.

    conncbf sweep task=consensus,coverage controller=global,local seed=1,2,3 -j 2

    The sweep folder is locked while the sweep runs; --resume reruns only the runs that are not
    complete (failed, interrupted, corrupt, never started) and says which it skipped.
    """
    args = [a for a in ctx.args if a not in ("-m", "--multirun")]
    try:
        check_flags("sweep", args)
    except ConnCBFError as e:
        fail(one_line(e), 2)
    if _hydra_info(args):  # Hydra takes --cfg/--info without --multirun: show the first job's
        from conncbf.pipeline.hydra_app import expand_sweep

        flags, i = [], 0
        while i < len(args):
            a = args[i]
            if a.startswith("-"):
                flags.append(a)
                if (a in ("--cfg", "-c", "-sc", "--shell-completion", "-p", "--package", "--info", "-i") \
                        and i + 1 < len(args) and "=" not in args[i + 1] and not args[i + 1].startswith("-")) or (a in ("-sc", "--shell-completion") and i + 1 < len(args)):
                    flags.append(args[i + 1])
                    i += 1
            i += 1
        rest = [a for a in args if a not in flags]
        try:
            combos = expand_sweep(rest)
        except USER_ERRORS as e:
            fail(one_line(e), 2)
        if len(combos) > 1:
            console.print(f"sweep of {len(combos)} jobs; the first: {' '.join(combos[0])}", highlight=False)
        return _pass_to_hydra([*flags, *combos[0]])
    _sweep_impl(args, jobs, resume, progress)


def _run_sweep(args: list[str], jobs: int, resume: str | None, progress: bool,
               sweep_id: str | None = None):
    """Run (or resume) a sweep (:func:`conncbf.pipeline.sweep.run_sweep`) and show its runs; return
    the :class:`~conncbf.pipeline.sweep.SweepOutcome`. Exits 2 on bad input (nothing written),
    128 + the signal when interrupted (saying how to resume)."""
    from conncbf.pipeline.sweep import Interrupted, run_sweep

    bar = _Bar() if progress else None
    try:
        outcome = run_sweep(args, jobs, resume, sweep_id, say=_say, on_progress=bar)
    except Interrupted as e:
        if bar:
            bar.close()
        console.print(str(e), style="yellow", highlight=False, markup=False, soft_wrap=True)
        raise typer.Exit(128 + e.signum) from None
    except USER_ERRORS as e:
        if bar:
            bar.close()
        fail(one_line(e), 2)
    if bar:
        bar.close()
    cat = outcome.catalog()
    _print_catalog(cat, title=f"sweep {outcome.plan.sweep_id} ({outcome.wall_s:.1f} s)", jobs=_slurm_jobs(cat))
    _print_guarantees(cat)
    return outcome


def _sweep_impl(args: list[str], jobs: int, resume: str | None, progress: bool, sweep_id: str | None = None) -> Path:
    """Run (or resume) a sweep; return its folder. Exits 1 (after the summary) when runs did not
    complete, 2 on bad input. ``sweep_id`` names a new sweep (default: a fresh id)."""
    outcome = _run_sweep(args, jobs, resume, progress, sweep_id)
    line = outcome.closing_line()
    if line:
        fail(line)
    return outcome.sweep_dir


#: at most this many runs are named in the sweep's "lost the guarantee" line
LOST_SHOWN = 5


def _print_guarantees(cat) -> None:
    """``k of n runs lost the guarantee: <run> (<losses>); ...`` over the runs whose filter claims
    one (catalog ``guarantee_lost`` not null); nothing when none does. The exit code is unchanged."""
    from conncbf.pipeline.manifest import read_manifest

    rows = [r for r in cat.iter_rows(named=True) if r["guarantee_lost"] is not None]
    claimed, lost = [], []
    for r in rows:
        try:
            g = ((read_manifest(Path(r["path"])) or {}).get("summary") or {}).get("guarantee") or {}
        except ConnCBFError:
            continue
        if g.get("claims"):
            claimed.append(r)
            if g.get("lost"):
                lost.append(f"{r['run']} ({_losses(g)})")
    if not claimed:
        return
    more = f"; … and {len(lost) - LOST_SHOWN} more (conncbf runs list --where guarantee_lost=true)" \
        if len(lost) > LOST_SHOWN else ""
    style = "bold red" if lost else "green"
    out.print(f"[{style}]{len(lost)} of {len(claimed)} runs lost the guarantee[/]"
              + (": " + "; ".join(lost[:LOST_SHOWN]) + more if lost else ""), highlight=False, soft_wrap=True)


def _fmt(v: object) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


SHOWN = ("run", "task", "controller", "n", "seed", "status", "min_lambda2", "min_distance", "final_H", "wall_s")


def _slurm_jobs(df) -> dict[str, str]:
    """run → SLURM job id (``<array>_<task>``) from each manifest's ``scheduler`` entry."""
    from conncbf.pipeline.manifest import read_manifest

    jobs = {}
    for run, path in zip(df["run"].to_list(), df["path"].to_list()):
        try:
            sched = (read_manifest(Path(path)) or {}).get("scheduler") or {}
        except ConnCBFError:
            continue
        if sched.get("job_id"):
            jobs[run] = str(sched["job_id"])
    return jobs


#: columns dropped first when a table does not fit the terminal (least telling first)
DROP_ORDER = ("wall_s", "final_H", "seed", "n", "min_distance")
#: the narrowest the run column gets before other columns are dropped
RUN_MIN = 24


def catalog_layout(cells: dict[str, list[str]], width: int) -> tuple[list[str], dict[str, str], list[str]]:
    """Which catalog columns to show at ``width`` characters: (shown, constants, dropped).

    A column with one value in every row (and more than one row) is said once in the caption instead
    (``task=coverage``); then the columns of :data:`DROP_ORDER` go until the others fit at their
    full width with at least :data:`RUN_MIN` characters for the run path, which alone folds. No cell
    is ever cut inside a word."""
    rows = len(next(iter(cells.values()), []))
    keep = ("run", "status")
    constants = {c: v[0] for c, v in cells.items() if c not in keep and rows > 1 and len(set(v)) == 1}
    shown = [c for c in cells if c not in constants]
    dropped: list[str] = []

    def need(cols: list[str]) -> int:  # rich: one space of padding each side, one border per column
        return sum(max(len(c), *(len(x) for x in cells[c])) + 3 for c in cols if c != "run") + RUN_MIN + 4

    for c in DROP_ORDER:
        if need(shown) <= width:
            break
        if c in shown:
            shown.remove(c)
            dropped.append(c)
    return shown, constants, dropped


def _print_catalog(df, title: str = "runs", jobs: dict[str, str] | None = None) -> None:
    cells = {c: [_fmt(v) for v in df[c].to_list()] for c in SHOWN}
    if jobs:
        cells["slurm_job"] = [jobs.get(r, "–") for r in df["run"].to_list()]
    shown, constants, dropped = catalog_layout(cells, out.width)
    caption = "  ".join(f"{c}={v}" for c, v in constants.items())
    if dropped:
        caption += ("  " if caption else "") + f"(not shown at {out.width} columns: {', '.join(dropped)}; --csv has all)"
    t = Table(title=title, caption=caption or None, show_lines=False)
    for c in shown:
        # run names are hive paths: fold them over lines; every other cell at its full width
        left = c in ("run", "task", "controller", "status", "slurm_job")
        t.add_column(c, justify="left" if left else "right", overflow="fold" if c == "run" else "ellipsis",
                     no_wrap=c != "run", min_width=RUN_MIN if c == "run" else max(len(c), *(len(x) for x in cells[c])))
    for i, row in enumerate(df.iter_rows(named=True)):
        style = {"completed": "", "failed": "red", "stopped": "magenta", "interrupted": "yellow",
                 "running": "cyan"}.get(row["status"], "red")
        t.add_row(*[cells[c][i] for c in shown], style=style)
    out.print(t)


@runs_app.command("list")
def runs_list(
    root: Path = typer.Argument(Path("results"), help="Results root, sweep directory or SWEEP_ID (under --root)."),
    where: list[str] = typer.Option(
        [], "--where", "-w", help="KEY OP VALUE, OP one of = (or ==) != > < >= <= (catalog column or dotted config key)."
    ),
    as_json: bool = typer.Option(False, "--json", help="JSON lines."),
    as_csv: bool = typer.Option(False, "--csv", help="CSV."),
    results: Path = typer.Option(Path("results"), "--root", "-r", help="Results root where a bare SWEEP_ID is looked up."),
) -> None:
    """List runs: task, controller, N, seed, status, min λ2, min distance, final H, wall time.

    conncbf runs list sweep-20261214-031508-fd8a02 --where "robots.n>=8" --where controller!=none
    """
    from conncbf.pipeline.catalog import catalog

    try:
        df = catalog(root, where, results=results)
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    if as_json:
        for row in df.drop("path").iter_rows(named=True):
            print(json.dumps(row, default=str))
    elif as_csv:
        sys.stdout.write(df.drop("path").write_csv())
    else:
        _print_catalog(df, title=f"runs in {root} ({len(df)})")


@runs_app.command("show")
def runs_show(
    run: str = typer.Argument(..., help="Run directory, or its id relative to --root."),
    root: Path = typer.Option(Path("results"), "--root", "-r"),
) -> None:
    """Show one run's manifest: status, config, versions, metrics and files."""
    from conncbf.pipeline.catalog import resolve_run
    from conncbf.pipeline.manifest import effective_status, read_manifest

    try:
        d = resolve_run(run, root)
        m = read_manifest(d)
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    assert m is not None
    m["status"] = effective_status(m, d)
    m.pop("traceback", None)
    out.print_json(json.dumps(m))


def _ratio_cells(delta: float | None, ratio: float | None) -> list[str]:
    return [_fmt(delta), _fmt(ratio)]


@runs_app.command("compare")
def runs_compare(
    runs: list[str] = typer.Argument(None, help="Two or more runs (dirs or ids under --root)."),
    where_a: list[str] = typer.Option([], "--a", help="Group A: KEY OP VALUE filters (repeatable)."),
    where_b: list[str] = typer.Option([], "--b", help="Group B: KEY OP VALUE filters (repeatable)."),
    root: Path = typer.Option(Path("results"), "--root", "-r", help="Results root (or sweep) for ids and groups."),
) -> None:
    """Compare runs: the config keys that differ, then metrics side by side with Δ and ratio
    columns against the first run; or two groups (``--a controller=global --b controller=local``)
    by their mean metrics per task (Δ = B − A, ratio = B / A; each mean with its run count).
    """
    from conncbf.pipeline.compare import compare_groups, compare_runs, delta_ratio

    runs = list(runs or [])
    try:
        if where_a or where_b:
            if runs or not (where_a and where_b):
                raise ConnCBFError("compare groups with both --a and --b (and no run arguments), or give two or more runs")
            _print_groups(compare_groups(root, where_a, where_b))
            return
        cmp = compare_runs(runs, root)
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    for n, r in zip(cmp.names, cmp.refs):
        out.print(f"{n}: {r}", highlight=False)
    t = Table(title="config differences")
    for c in ("key", *cmp.names):
        t.add_column(c)
    for k, vals in cmp.config_diff:
        t.add_row(k, *[_fmt(v) for v in vals])
    out.print(t)
    s = Table(title="metrics (Δ = X − A, ratio = X / A)")
    s.add_column("metric")
    for n in cmp.names:
        s.add_column(n, justify="right")
    for n in cmp.names[1:]:
        s.add_column(f"Δ {n}", justify="right")
        s.add_column(f"ratio {n}", justify="right")
    s.add_row("status", *[_fmt(x) for x in cmp.status], *["", ""] * (len(cmp.names) - 1))
    for k, row in cmp.metrics:
        extra = [c for v in row[1:] for c in _ratio_cells(*delta_ratio(row[0], v))]
        s.add_row(k, *[_fmt(x) for x in row], *extra)
    out.print(s)


def _print_groups(g) -> None:
    """One table per task; a mean taken over fewer runs than the group holds shows "(k of n)"."""
    for tc in g.tasks:
        t = Table(title=f"task {tc.task}   A: {' '.join(g.where_a)} (n={tc.runs_a})   "
                        f"B: {' '.join(g.where_b)} (n={tc.runs_b})   mean per group; Δ = B − A")
        for c in ("metric", "A", "B", "Δ", "ratio"):
            t.add_column(c, justify="left" if c == "metric" else "right")
        for m in tc.metrics:
            a = _fmt(m.a) + (f" ({m.n_a} of {tc.runs_a})" if m.n_a < tc.runs_a else "")
            b = _fmt(m.b) + (f" ({m.n_b} of {tc.runs_b})" if m.n_b < tc.runs_b else "")
            t.add_row(m.metric, a, b, *_ratio_cells(m.delta, m.ratio))
        out.print(t)
    for name, only in (("A", g.only_a), ("B", g.only_b)):
        for task, n in only.items():
            console.print(f"[yellow]note:[/] {n} completed run(s) of task {task} in group {name} only: not compared",
                          highlight=False)


def _resolve_sources(sources: list[str], root: Path) -> list[Path]:
    out_paths = []
    for src in sources:
        p = Path(src)
        if not p.exists() and (root / src).exists():
            p = root / src
        if not p.exists():
            raise ConnCBFError(f"{src}: no such sweep, run or directory (also looked in {root})")
        out_paths.append(p)
    return out_paths


def _print_report(res, md: bool = True) -> None:
    for n in res.notes:
        console.print(f"[yellow]note:[/] {n}", highlight=False)
    if md and (res.out / "summary.md").exists():
        out.print((res.out / "summary.md").read_text(), highlight=False, markup=False)
    out.print(f"report → {res.out}" + (f"  (PDF: {res.pdf})" if res.pdf else ""), highlight=False)


@app.command()
def report(
    sources: list[str] = typer.Argument(..., help="Sweep id/dir, results root or run dirs."),
    output: Path = typer.Option(Path("report"), "-o", "--output",
                                help="Report folder (it holds one report: the previous report's files are replaced)."),
    pdf: bool | None = typer.Option(None, "--pdf/--no-pdf", show_default=False, help=PDF_HELP),
    png: bool = typer.Option(True, "--png/--no-png", help="PNG previews (matplotlib)."),
    root: Path = typer.Option(Path("results"), "--root", "-r", help="Results root for sweep ids."),
) -> None:
    """The paper's figures from stored runs: data/*.csv (paper layout), figures.tex, PNGs, summary.md.

    Runs that are not the paper's experiments as stored (any other sweep, or a named experiment
    with changed keys) get the study report: grouped seed statistics, paired comparisons, verdicts
    and figures over time (in -o, or in -o/study next to the paper's figures for a mixed set).
    Corrupt runs (checksums) are skipped with a note.
    """
    from conncbf.report import build_report
    from conncbf.report.latex import pdf_error

    try:
        paths = _resolve_sources(sources, root)
        res = build_report(paths if len(paths) > 1 else paths[0], output, pdf=pdf is not False, png=png)
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    _print_report(res)
    if res.companion is not None:
        out.print(f"runs outside the paper set (or changed paper experiments): study report → {res.companion.out}",
                  highlight=False)
    if res.kind == "paper" and not res.claims:
        fail("no claim of the paper could be checked on these runs (see the notes above)")
    if (err := pdf_error(pdf, res.pdf, res.notes)) is not None:
        fail(err)
    if not res.all_passed:
        raise typer.Exit(1)


@app.command()
def reproduce(
    output: Path = typer.Option(Path("paper_report"), "-o", "--output", help="Report directory."),
    jobs: int = typer.Option(os.cpu_count() or 1, "-j", "--jobs", min=1, help="Parallel jobs."),
    root: Path = typer.Option(Path("results"), "--root", "-r", help="Results root."),
    pdf: bool | None = typer.Option(None, "--pdf/--no-pdf", show_default=False, help=PDF_HELP),
) -> None:
    """Run the paper's experiment set as one sweep, then `report` on it (about a minute on 2 cores)."""
    from conncbf.paper import LAUNCH_ORDER
    from conncbf.pipeline.manifest import new_id
    from conncbf.report import build_report
    from conncbf.report.latex import pdf_error

    t0 = time.perf_counter()
    ctx_args = [f"paper={','.join(LAUNCH_ORDER)}", f"output.root={root}"]
    # the report is on the sweep launched here, by its own id (never "the newest folder" of root,
    # which another job may be writing)
    sweep_dir = _sweep_impl(ctx_args, jobs, None, True, sweep_id=new_id("sweep-"))
    try:
        res = build_report(sweep_dir, output, pdf=pdf is not False, png=True)
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    _print_report(res)
    out.print(f"reproduce: {time.perf_counter() - t0:.1f} s wall, sweep {sweep_dir}", highlight=False)
    if (err := pdf_error(pdf, res.pdf, res.notes)) is not None:
        fail(err)
    if not res.all_passed:
        fail("some claims of the paper did not hold (see summary.md)")


def _study_overrides(name: str, extra: list[str]) -> list[str]:
    """``+studies=NAME`` plus the preset's ``hydra.sweeper.params`` as sweep overrides; ``extra``
    overrides (``key=value``) replace the preset's axis of the same key or add one."""
    from importlib import resources

    from omegaconf import OmegaConf

    f = resources.files("conncbf.experiments") / "studies" / f"{name}.yaml"
    if not f.is_file():
        avail = sorted(p.name[:-5] for p in (resources.files("conncbf.experiments") / "studies").iterdir()
                       if p.name.endswith(".yaml"))
        raise ConnCBFError(f"study {name!r}: no conncbf/experiments/studies/{name}.yaml; available: {', '.join(avail)}")
    params = OmegaConf.select(OmegaConf.load(str(f)), "hydra.sweeper.params") or {}
    axes = {str(k): str(v) for k, v in params.items()}
    rest = []
    for o in extra:
        k = o.split("=", 1)[0]
        if k in axes:
            axes[k] = o.split("=", 1)[1]
        else:
            rest.append(o)
    return [f"+studies={name}", *[f"{k}={v}" for k, v in axes.items()], *rest]


@app.command(context_settings=PASS)
def study(
    ctx: typer.Context,
    name: str = typer.Argument(..., help="A shipped study: conncbf/experiments/studies/NAME.yaml, e.g. global_vs_local."),
    jobs: int = typer.Option(os.cpu_count() or 1, "-j", "--jobs", min=1, help="Parallel jobs."),
    output: Path | None = typer.Option(None, "-o", "--output", help="Report folder (default study_report/NAME)."),
    root: Path = typer.Option(Path("results"), "--root", "-r", help="Results root."),
    pdf: bool | None = typer.Option(None, "--pdf/--no-pdf", show_default=False, help=PDF_HELP),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Live progress bar."),
) -> None:
    """Run a shipped study as one sweep, then report it (grouped statistics, figures), e.g.

    conncbf study global_vs_local -j 2          (extra overrides replace an axis: seed=1,2)
    """
    from conncbf.report import build_report
    from conncbf.report.latex import pdf_error

    t0 = time.perf_counter()
    try:
        check_flags("study", list(ctx.args))
        overrides = _study_overrides(name, list(ctx.args))
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    overrides.append(f"output.root={root}")
    # the report is on the sweep launched here (never "the newest folder" of a root others write in)
    outcome = _run_sweep(overrides, jobs, None, progress)
    line = outcome.closing_line()
    incomplete = line is not None
    if incomplete:
        _say(f"note: {line}; reporting the completed ones")
    sweep_dir = outcome.sweep_dir
    sim_wall = time.perf_counter() - t0
    try:
        res = build_report(sweep_dir, output or Path("study_report") / name, pdf=pdf is not False, png=True, kind="study")
    except USER_ERRORS as e:
        fail(one_line(e), 2)
    _print_report(res)
    if (err := pdf_error(pdf, res.pdf, res.notes)) is not None:
        fail(err)
    out.print(f"study {name}: sweep {sim_wall:.1f} s, total {time.perf_counter() - t0:.1f} s wall, sweep {sweep_dir}",
              highlight=False)
    if incomplete:
        raise typer.Exit(1)  # reported, but not every run completed (named above)


@app.command()
def regress(
    update: bool = typer.Option(False, "--update", help="Rewrite conncbf/experiments/paper/metrics.csv from this run."),
    only: list[str] = typer.Option([], "--only", help="Experiment names (default: the whole paper set)."),
) -> None:
    """Rerun the paper set; compare with the stored metrics of record and check the paper's claims."""
    from conncbf.paper import EXPERIMENTS, record

    names = tuple(only) or EXPERIMENTS
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad:
        fail(f"--only {bad[0]}: unknown experiment; available: {', '.join(EXPERIMENTS)}", 2)
    if update:
        if only:
            fail("--update rewrites the whole table: run it without --only", 2)
        try:
            path = record.checkout_metrics_path()  # refuse before simulating anything
        except USER_ERRORS as e:
            fail(one_line(e), 2)
    measured = record.compute_metrics(names)
    if update:
        out.print(f"wrote {record.update(measured, path)}", highlight=False)
        return
    cmp = record.compare(measured)
    t = Table(title="regression vs conncbf/experiments/paper/metrics.csv")
    for c in cmp.columns:
        t.add_column(c)
    for row in cmp.iter_rows(named=True):
        t.add_row(*[_fmt(v) for v in row.values()], style="" if row["pass"] else "red")
    out.print(t)
    from conncbf.paper.claims import headline, tally

    notes: list[str] = []
    claims = record.claims_of(measured, notes)
    ct = Table(title="claims of the paper (conncbf.paper.claims)")
    for c in ("claim", "experiment", "value", "threshold (compared with)", "verdict"):
        ct.add_column(c)
    for v in claims:
        ct.add_row(v["claim"], v["experiment"], _fmt(v["value"]), v["compared"], v["verdict"],
                   style="red" if v["verdict"] == "FAIL" else "")
    out.print(ct)
    out.print(headline(claims), highlight=False)
    for n in notes if only else []:
        console.print(f"[yellow]note:[/] {n}", highlight=False)
    n_bad = int((~cmp["pass"]).sum())
    n_claims = tally(claims).n_failed
    if n_bad or n_claims:
        fail(f"{n_bad} metrics off their stored values, {n_claims} tested claims of the paper failed")


def _version(value: bool) -> None:
    if value:
        from conncbf.pipeline.manifest import git_state, versions

        g = git_state()
        sha = f" (git {g['sha'][:12]}{', dirty' if g.get('dirty') else ''})" if g.get("sha") else ""
        print(f"conncbf {versions()['conncbf']}{sha}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", help="Print the version and exit.", is_eager=True,
                                 callback=_version),
) -> None:
    """Connectivity maintenance with Control Barrier Functions: run, sweep, catalog and report experiments.

    Shell completion (commands, config groups and keys): eval "$(conncbf -sc install=bash)".
    """


COMMANDS = ("run", "sweep", "runs", "report", "reproduce", "regress", "study")


def _completion(argv: list[str]) -> int:
    """``conncbf -sc install=bash|query=bash|uninstall=bash``: Hydra's completion, which knows the
    config groups and keys, with the subcommand word taken out of the line (and command names
    completed when the line has none yet)."""
    if any("query=" in a for a in argv):
        line = os.environ.get("COMP_LINE", "")
        words = line.split()
        if len(words) < 2 or (len(words) == 2 and not line.endswith(" ")):
            print(" ".join(c for c in COMMANDS if c.startswith(words[1] if len(words) == 2 else "")))
            return 0
        if words[1] not in ("run", "sweep"):
            return 0
        os.environ["COMP_LINE"] = " ".join([words[0], *words[2:]]) + (" " if line.endswith(" ") else "")
    from conncbf.pipeline.hydra_app import call_hydra

    try:
        call_hydra(argv)
    except USER_ERRORS as e:
        console.print(f"[bold red]error:[/] {one_line(e)}", highlight=False)
        return 2
    return 0


def main() -> None:
    from conncbf.pipeline.manifest import ARGV_ENV

    argv = sys.argv[1:]
    # the command as the user typed it, for the manifests (workers see Hydra's argv, or none)
    os.environ[ARGV_ENV] = json.dumps(["conncbf", *argv])
    if argv and (argv[0] in ("-sc", "--shell-completion") or argv[0].startswith("--shell-completion=")):
        sys.exit(_completion(argv))
    try:
        app()
    except KeyboardInterrupt:
        console.print("[yellow]interrupted[/]")
        sys.exit(130)


if __name__ == "__main__":
    main()
