"""Sweeps and single runs, from overrides to recorded runs: plan, launch, resume, account.

:func:`plan_sweep` turns the overrides into jobs before anything is written: it expands the
cartesian product with Hydra's parser, composes each job's config once (Hydra's Compose API,
``hydra`` node included, so each job's folder is Hydra's own ``hydra.sweep.subdir``), resolves
``output.root`` once after interpolation, checks every path (inside the root, no two jobs in one
folder, no symlink out of the root) and builds each job's :class:`~conncbf.pipeline.build.RunSpec`
once (the range checks). :func:`run_sweep` then locks the sweep folder, writes ``sweep.json`` and
runs the jobs that are not complete yet:

* by default each job in its own process, forked from this one (at most ``jobs`` at a time): the
  child receives the composed config and the validated spec, so nothing is composed or built
  again; a child killed by a signal (the OOM killer's SIGKILL) costs only its own run, recorded
  ``failed`` with the signal, and the others go on (a joblib pool loses every run in flight and
  its queue when one worker dies: ``TerminatedWorkerError``);
* with a ``hydra/launcher=...`` override (``slurm``, ``submitit_local``, ``joblib``) through Hydra's
  multirun and that launcher; each job then composes and builds its config where it runs.

:func:`run_single` is ``conncbf run``: the same plan for one job, run in this process.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from conncbf.errors import ConnCBFError

#: keys conncbf sets itself (the results root is ``output.root``; the ids are fresh or --resume's)
_FORBIDDEN = {
    "hydra.run.dir": "conncbf places a run in output.root/<run id>: set output.root instead",
    "hydra.sweep.dir": "conncbf places a sweep in output.root/<sweep id>: set output.root instead",
    "output.sweep_id": "set by conncbf (a fresh id; `conncbf sweep --resume ID` for an existing sweep)",
    "output.run_id": "set by conncbf (a fresh id for each run)",
}
#: overrides of the launcher (its config group and its keys): Hydra's launch applies them, the
#: plan of the jobs' configs leaves them out
LAUNCHER_KEYS = ("hydra/", "hydra.launcher.")
#: a run's error in the sweep's closing line is cut to this many characters
ERROR_SHOWN = 160
#: at most this many incomplete runs are named in the closing line
RUNS_SHOWN = 5


class Interrupted(ConnCBFError):
    """The sweep was stopped by SIGINT or SIGTERM (``signum``); ``--resume`` completes it."""

    def __init__(self, sweep_dir: Path, signum: int) -> None:
        # the bare id where `--resume ID` finds it (./results/ID), else the folder
        ref = sweep_dir.name if (Path("results") / sweep_dir.name).absolute() == sweep_dir.absolute() else sweep_dir
        super().__init__(f"interrupted; resume with `conncbf sweep --resume {ref}`")
        self.sweep_dir, self.signum = sweep_dir, signum


@dataclass
class Job:
    """One run of a plan: its overrides, folder, composed config, hash and (if it will run) spec."""

    overrides: list[str]
    run: str  # the folder relative to the sweep (Hydra's hydra.sweep.subdir), or the run id
    run_dir: Path
    run_id: str
    cfg: DictConfig
    config_hash: str
    prior: str = "not started"  # what the folder held before the launch (runner.prior_state)
    spec: Any = None  # RunSpec, built for the jobs that run
    #: the first job of the plan with this job's config hash, when that is not this job: this job
    #: is a copy of it (runner.copy_run), never run itself
    same_as: Job | None = None

    @property
    def todo(self) -> bool:
        return self.prior not in ("completed", "stopped")

    @property
    def runs(self) -> bool:
        """Will this job be executed (not complete yet, and no copy)?"""
        return self.todo and self.same_as is None


@dataclass
class SweepPlan:
    sweep_id: str
    sweep_dir: Path
    root: Path
    overrides: list[str]  # as stored in sweep.json
    jobs: list[Job]
    launcher: str | None  # a Hydra launcher chosen by override (None: conncbf's forked processes)
    n_jobs: int
    notes: list[str] = field(default_factory=list)  # said before the launch (warnings, caps, resume)
    resumed: bool = False

    @property
    def copies(self) -> list[Job]:
        """The jobs that are the same run as an earlier job of the plan (equal config hash)."""
        return [j for j in self.jobs if j.same_as is not None]

    def start_line(self) -> str:
        """``sweep ID: n runs (k the same as another: run once)[ (r to run, c to copy)], how → folder``."""
        k = len(self.copies)
        runs, copies = sum(j.runs for j in self.jobs), sum(j.todo and j.same_as is not None for j in self.jobs)
        how = f", {self.n_jobs} at a time" if self.launcher in (None, "joblib") else f", hydra/launcher={self.launcher}"
        left = f" ({runs} to run" + (f", {copies} to copy" if copies else "") + ")" if self.resumed else ""
        same = f" ({k} the same as another: run once)" if k else ""
        return f"sweep {self.sweep_id}: {len(self.jobs)} runs{same}{left}{how} → {self.sweep_dir}"


@dataclass
class RunResult:
    run: str
    status: str
    error: str | None = None


@dataclass
class SweepOutcome:
    plan: SweepPlan
    results: dict[str, RunResult]
    wall_s: float
    launched: int

    @property
    def sweep_dir(self) -> Path:
        return self.plan.sweep_dir

    @property
    def incomplete(self) -> list[RunResult]:
        return [r for r in self.results.values() if r.status != "completed"]

    def catalog(self):
        """The catalog rows (:func:`conncbf.pipeline.catalog.catalog`) of this sweep's own runs."""
        import polars as pl

        from conncbf.pipeline.catalog import SCHEMA, catalog

        if not self.sweep_dir.is_dir():
            return pl.DataFrame(schema=SCHEMA)
        cat = catalog(self.sweep_dir)
        return cat.filter(pl.col("run").is_in(list(self.results)))

    def closing_line(self) -> str | None:
        """``k of n runs did not complete: run (status: error); ...``, or None when all did."""
        bad = self.incomplete
        if not bad:
            return None
        parts = []
        for r in bad[:RUNS_SHOWN]:
            err = " ".join((r.error or "").split())
            err = err if len(err) <= ERROR_SHOWN else err[: ERROR_SHOWN - 1] + "…"
            parts.append(f"{r.run} ({r.status}{': ' + err if err else ''})")
        more = f"; … and {len(bad) - RUNS_SHOWN} more" if len(bad) > RUNS_SHOWN else ""
        return f"{len(bad)} of {len(self.results)} runs did not complete: {'; '.join(parts)}{more}"


# --------------------------------------------------------------------------------------- plan


def _key(o: Any) -> str:
    return o.get_key_element().lstrip("+~")


def check_sweep_overrides(overrides: list[str]) -> str | None:
    """Refuse what conncbf sets itself or what cannot be swept; return the ``hydra/launcher``
    option when the overrides choose one (else None)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from conncbf.pipeline.config import check_overrides

    launcher = None
    for o in OverridesParser.create().parse_overrides(overrides=list(overrides)):
        key = _key(o)
        if key in _FORBIDDEN:
            raise ConnCBFError(f"{o.input_line}: {_FORBIDDEN[key]}")
        if key == "output.root" and o.is_sweep_override():
            raise ConnCBFError(f"{o.input_line}: one sweep has one results root; sweep each root separately")
        if key == "hydra/launcher" and o.value() is not None:
            launcher = o.get_value_element_as_str()
        elif key.startswith("hydra.launcher.") and launcher is None:
            launcher = "joblib"  # the config's default launcher, configured by hand
    check_overrides([o for o in overrides if not o.lstrip("+~").startswith("hydra")])
    return launcher


def _compose(combos: list[list[str]]) -> list[tuple[DictConfig, str]]:
    """Each job's config (``hydra`` node removed, as a Hydra job sees it) and its run folder
    relative to the sweep (``hydra.sweep.subdir``, resolved as Hydra resolves it).

    Hydra's composition (the defaults tree) costs ~0.3 s per config here; a sweep's jobs mostly
    differ in plain values (``seed=3``, ``robots.n=8``), which do not change the defaults tree. So
    each distinct set of the other overrides (config groups, ``+``/``~``, ``hydra.*``) is composed
    once, and the plain values are applied to a copy with Hydra's own override step
    (``ConfigLoaderImpl._apply_overrides_to_config``, what Hydra does after composing), with
    ``hydra.overrides.task`` and ``hydra.job.override_dirname`` set as Hydra sets them.
    """
    import copy
    import re

    from hydra import compose, initialize_config_module
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import read_write

    from conncbf.pipeline.config import config_groups

    groups = set(config_groups())
    parser = OverridesParser.create()

    def plain_value(o: Any) -> bool:
        key = o.key_or_group
        return (not o.is_hydra_override() and o.package is None and not (o.is_add() or o.is_force_add() or o.is_delete())
                and "/" not in key and ("." in key or key not in groups))

    bases: dict[tuple[str, ...], DictConfig] = {}
    out = []
    with initialize_config_module(config_module="conncbf.conf", version_base="1.3"):
        for combo in combos:
            # hydra/<group>=... selects a launcher plugin's config and hydra.launcher.* sets its keys:
            # the plan needs neither (Hydra's launch applies both), and without the group selected
            # here the keys would not compose
            parsed = parser.parse_overrides([o for o in combo if not o.lstrip("+~").startswith(LAUNCHER_KEYS)])
            values = [o for o in parsed if plain_value(o)]
            rest = tuple(str(o.input_line) for o in parsed if not plain_value(o))
            if rest not in bases:
                bases[rest] = compose(config_name="config", overrides=list(rest), return_hydra_config=True)
            cfg = copy.deepcopy(bases[rest])
            ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
            task = [o for o in parsed if not o.is_hydra_override()]
            with read_write(cfg.hydra), open_dict(cfg.hydra):
                d = cfg.hydra.job.config.override_dirname
                cfg.hydra.overrides.task = [str(o.input_line) for o in task]
                lines = sorted(str(o.input_line) for o in task if o.key_or_group not in d.exclude_keys)
                cfg.hydra.job.override_dirname = re.sub("[=]", d.kv_sep, d.item_sep.join(lines))
            job = copy.deepcopy(cfg)
            with open_dict(job):
                del job["hydra"]
            OmegaConf.to_container(job, resolve=True)  # a value that does not resolve is named first
            HydraConfig.instance().set_config(cfg)
            out.append((job, str(OmegaConf.select(cfg, "hydra.sweep.subdir") or "")))
    return out


def resolve_root(cfgs: list[DictConfig]) -> Path:
    """The one results root of these configs: ``output.root`` after interpolation, absolute;
    refused when jobs disagree or when it is the file-system root (checked writable)."""
    from conncbf.pipeline.hydra_app import check_output_root

    roots = {str(c.output.root) for c in cfgs}
    if len(roots) > 1:
        raise ConnCBFError(f"output.root resolves to {len(roots)} folders in this sweep ({', '.join(sorted(roots))}); "
                           "one sweep has one results root")
    (text,) = roots
    root = Path(os.path.expanduser(text))
    root = root if root.is_absolute() else Path.cwd() / root
    if root.resolve() == Path(root.anchor):
        raise ConnCBFError(f"output.root={text}: the file-system root is not a results root")
    check_output_root(Path(os.path.expanduser(text)))  # named as the user wrote it
    return root


def _check_paths(root: Path, sweep_dir: Path | None, jobs: list[Job]) -> None:
    """Every folder inside the root (symlinks followed), one folder per job, none the sweep's own."""
    from conncbf.pipeline.hydra_app import check_inside

    if sweep_dir is not None:
        check_inside(sweep_dir, root)
    seen: dict[Path, Job] = {}
    for j in jobs:
        if sweep_dir is not None and j.run_dir.resolve() == sweep_dir.resolve():
            raise ConnCBFError("the sweep has no key=value override to name its run folder by "
                               "(give one, e.g. seed=1, or use `conncbf run` for one run)")
        check_inside(j.run_dir, root)
        other = seen.setdefault(j.run_dir, j)
        if other is not j:
            raise ConnCBFError(
                f"two jobs would write the same folder {j.run}: {' '.join(other.overrides)} and "
                f"{' '.join(j.overrides)} (a repeated value, or a hydra.sweep.subdir without every swept key)")


def _load_meta(resume: str) -> tuple[Path, dict]:
    """``(sweep folder, sweep.json)`` of ``--resume`` (a path, or an id under ``results``)."""
    p = Path(resume)
    sweep_dir = p if (p / "sweep.json").exists() else Path("results") / resume
    meta_p = sweep_dir / "sweep.json"
    if not meta_p.is_file():
        raise ConnCBFError(f"--resume {resume}: no sweep.json in {sweep_dir}")
    try:
        meta = json.loads(meta_p.read_bytes())
    except (OSError, ValueError) as e:
        raise ConnCBFError(f"{meta_p}: unreadable ({' '.join(str(e).split())})") from None
    ov = meta.get("overrides") if isinstance(meta, dict) else None
    if not isinstance(ov, list) or not all(isinstance(o, str) for o in ov):
        raise ConnCBFError(f"{meta_p}: not a conncbf sweep record (no list of overrides)")
    return sweep_dir, meta


def usable_jobs(requested: int, n_runs: int) -> tuple[int, str | None]:
    """``(jobs, note)``: ``requested`` capped at this machine's cores (with a note) and at the
    number of runs to launch."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    note = None
    n = max(1, int(requested))
    if n > cores:
        note = f"-j {n} is more than this machine's {cores} cores: running {cores} at a time"
        n = cores
    return max(1, min(n, n_runs)), note


def plan_sweep(overrides: list[str], jobs: int, resume: str | None = None, sweep_id: str | None = None) -> SweepPlan:
    """Everything a sweep will do, checked, before anything is written (see the module doc)."""
    from conncbf.pipeline.build import build, config_warnings
    from conncbf.pipeline.config import config_hash
    from conncbf.pipeline.hydra_app import check_folder_names, expand_sweep
    from conncbf.pipeline.manifest import new_id
    from conncbf.pipeline.preflight import estimate_line, run_estimate
    from conncbf.pipeline.runner import prior_state

    overrides = [o for o in overrides if o not in ("-m", "--multirun")]
    if resume:
        sweep_dir, meta = _load_meta(resume)
        if overrides and overrides != meta["overrides"]:
            raise ConnCBFError("--resume reruns the sweep's own overrides; do not pass new ones")
        overrides = list(meta["overrides"])
        sweep_dir = sweep_dir.absolute()
        sweep_id = sweep_dir.name
    else:
        sweep_id = sweep_id or new_id("sweep-")
    launcher = check_sweep_overrides(overrides)
    combos = expand_sweep(overrides)
    check_folder_names(combos)
    if len(combos) > 1 and not resume:
        # a bad value every job shares (a typo in an override) is named by the first job alone,
        # before the others are composed and built: a study has hundreds (~25 s to plan)
        ((cfg0, _),) = _compose(combos[:1])
        try:
            build(cfg0)
        except ConnCBFError as e:
            raise ConnCBFError(f"{e} (job: {' '.join(combos[0])})") from None
    composed = _compose(combos)
    # resumed: the folder given is the sweep (wherever it was moved); output.root is not in the hash
    root = sweep_dir.parent if resume else resolve_root([c for c, _ in composed])
    sweep_dir = root / sweep_id
    plan_jobs = []
    for combo, (cfg, subdir) in zip(combos, composed):
        cfg.output.root, cfg.output.sweep_id = str(root), sweep_id
        h = config_hash(cfg)  # resolves every value: a missing ${oc.env:...} is named here
        plan_jobs.append(Job(list(combo), subdir, sweep_dir / subdir, f"{sweep_id}/{subdir}".rstrip("/"), cfg, h))
    _check_paths(root, sweep_dir, plan_jobs)
    first: dict[str, Job] = {}
    for j in plan_jobs:  # one config, one run: the first job of each hash runs, the others copy it
        src = first.setdefault(j.config_hash, j)
        if src is not j:
            j.same_as = src
    notes: list[str] = []
    warned: Counter[str] = Counter()
    for j in plan_jobs:
        if resume:
            j.prior = prior_state(j.run_dir, j.config_hash)
        if not j.todo:
            continue
        try:
            j.spec = build(j.cfg)
        except ConnCBFError as e:
            extra = f" (job: {' '.join(j.overrides)})" if len(combos) > 1 else ""
            raise ConnCBFError(f"{e}{extra}") from None
        warned.update(config_warnings(j.spec))
    for w, n in warned.items():
        notes.append("warning: " + w + (f" ({n} of {len(combos)} jobs)" if len(combos) > 1 else ""))
    todo = [j for j in plan_jobs if j.runs]  # the runs that execute (copies take no simulation)
    if launcher in (None, "joblib"):
        n_jobs, note = usable_jobs(jobs, len(todo))
        if note:
            notes.append("note: " + note)
    else:  # a cluster launcher: its own parallelism
        n_jobs = jobs
    longest = max(todo, key=lambda j: run_estimate(j.cfg)[1], default=None)
    line = estimate_line(longest.cfg) if longest is not None else None
    if line:
        total = sum(run_estimate(j.cfg)[1] for j in todo) / n_jobs
        notes.append(f"note: {line} (the longest of {len(todo)} runs; all in about {total / 60:.2g} min at "
                     f"{n_jobs} at a time)")
    if resume:
        notes.append(resume_line(plan_jobs))
    return SweepPlan(sweep_id, sweep_dir, root, overrides, plan_jobs, launcher, n_jobs, notes, bool(resume))


def resume_line(jobs: list[Job]) -> str:
    """``resume: skipping k of n runs (complete or stopped); rerunning r (failed a, ...)[; copying c
    (not started b, ...)]``: the copies are the jobs made again from the run they are the same as."""
    again = Counter(j.prior for j in jobs if j.runs)
    copy = Counter(j.prior for j in jobs if j.todo and not j.runs)
    done = len(jobs) - sum(again.values()) - sum(copy.values())

    def detail(c: Counter[str]) -> str:
        d = ", ".join(f"{k} {v}" for k, v in sorted(c.items()))
        return f" ({d})" if d else ""

    return (f"resume: skipping {done} of {len(jobs)} runs (complete or stopped); rerunning "
            f"{sum(again.values())}{detail(again)}"
            + (f"; copying {sum(copy.values())}{detail(copy)}" if copy else ""))


# ------------------------------------------------------------------------------------- launch


def run_sweep(overrides: list[str], jobs: int, resume: str | None = None, sweep_id: str | None = None, *,
              say: Callable[[str], None] = print,
              on_progress: Callable[[Counter[str], int], None] | None = None) -> SweepOutcome:
    """Plan (:func:`plan_sweep`), then run the sweep's incomplete jobs; return every job's status.

    ``say`` gets the lines to show before the launch (warnings, notes, the resume line, the
    sweep's folder); ``on_progress(counts, total)`` is called about twice a second while the jobs
    run (counts of final statuses so far). Raises :class:`Interrupted` on SIGINT/SIGTERM (the runs
    in flight are stopped and left ``interrupted``), :class:`ConnCBFError` on bad input (nothing
    written then).
    """
    from conncbf.pipeline.atomic import atomic_write_bytes
    from conncbf.pipeline.locks import locked
    from conncbf.pipeline.manifest import now_iso

    plan = plan_sweep(overrides, jobs, resume, sweep_id)
    for n in plan.notes:
        say(n)
    todo = [j for j in plan.jobs if j.todo]
    runs = [j for j in todo if j.runs]
    results: dict[str, RunResult] = {j.run: RunResult(j.run, j.prior) for j in plan.jobs if not j.todo}
    t0 = time.perf_counter()
    if not todo:  # nothing to launch: no lock taken, no launcher started
        return _outcome(plan, results, t0, 0)
    plan.sweep_dir.mkdir(parents=True, exist_ok=True)
    with locked(plan.sweep_dir, "sweep"), _signals_raise(plan.sweep_dir):
        # same_as: each copy's folder -> its source's (a Hydra launcher's jobs read it: a copy is not run)
        meta: dict[str, Any] = {"sweep_id": plan.sweep_id, "overrides": plan.overrides, "jobs": plan.n_jobs,
                "n_runs": len(plan.jobs), "same_as": {j.run: j.same_as.run for j in plan.copies if j.same_as},
                "started": now_iso()}
        atomic_write_bytes(plan.sweep_dir / "sweep.json", json.dumps(meta, indent=2).encode())
        say(plan.start_line())
        stop = threading.Event()
        poll = _poller(plan, results, meta["started"], on_progress, stop) if on_progress else None
        try:
            if plan.launcher is None:
                _launch_forked(plan, runs, results)
            else:
                if runs:
                    _launch_hydra(plan)
                _copy_jobs(plan, [j for j in todo if not j.runs], results)
        finally:
            stop.set()
            if poll:
                poll.join(timeout=5)
    return _outcome(plan, results, t0, len(runs))


def _copy_jobs(plan: SweepPlan, copies: list[Job], results: dict[str, RunResult]) -> None:
    """Make each copy from its source's folder, in this process (:func:`~conncbf.pipeline.runner.copy_run`)."""
    from conncbf.pipeline.runner import copy_run

    for j in copies:
        assert j.same_as is not None
        m = copy_run(j.same_as.run_dir, j.cfg, j.run_dir, j.run_id, j.overrides, save_config=plan.launcher is None)
        st = str(m.get("status"))
        results[j.run] = RunResult(j.run, j.prior if st == "skipped" else st, m.get("error"))


def _outcome(plan: SweepPlan, results: dict[str, RunResult], t0: float, launched: int) -> SweepOutcome:
    """Every job's final status: its manifest as read now (``corrupt`` when unreadable), or what its
    process reported when it left none (a folder it could not create, a lock held elsewhere)."""
    from conncbf.pipeline.manifest import read_manifest, run_status

    final: dict[str, RunResult] = {}
    for j in plan.jobs:
        got = results.get(j.run)
        if got is not None and got.status == "locked":
            final[j.run] = got
            continue
        try:
            m = read_manifest(j.run_dir)
        except ConnCBFError as e:
            final[j.run] = RunResult(j.run, "corrupt", str(e))
            continue
        except OSError as e:
            m, got = None, got or RunResult(j.run, "failed", str(e))
        if m is None:
            final[j.run] = got or RunResult(j.run, "missing", "the launcher left no manifest")
            continue
        st, problem = run_status(m, j.run_dir, deep=False)
        final[j.run] = RunResult(j.run, st, problem or m.get("error"))
    return SweepOutcome(plan, final, time.perf_counter() - t0, launched)


@contextlib.contextmanager
def _signals_raise(sweep_dir: Path):
    """SIGINT and SIGTERM raise :class:`Interrupted` in this (the main) thread for the body."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise Interrupted(sweep_dir, signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _poller(plan: SweepPlan, results: dict[str, RunResult], since: str,
            on_progress: Callable[[Counter[str], int], None], stop: threading.Event) -> threading.Thread:
    """A thread calling ``on_progress`` with the final statuses so far: the jobs' reported results,
    else (a Hydra launcher) their manifests written since the launch."""
    from conncbf.pipeline.manifest import read_manifest

    def counts() -> Counter[str]:
        c: Counter[str] = Counter()
        for j in plan.jobs:
            r = results.get(j.run)
            if r is not None:
                c[r.status] += 1
                continue
            if plan.launcher is None:
                continue
            try:
                m = read_manifest(j.run_dir) or {}
            except (ConnCBFError, OSError):
                continue
            if m.get("status") in ("completed", "failed", "stopped") and str(m.get("started")) >= since:
                c[m["status"]] += 1
        return c

    def loop() -> None:
        while True:
            on_progress(counts(), len(plan.jobs))
            if stop.wait(0.5):
                on_progress(counts(), len(plan.jobs))
                return

    th = threading.Thread(target=loop, name="conncbf-sweep-progress", daemon=True)
    th.start()
    return th


def _launch_hydra(plan: SweepPlan) -> None:
    """The sweep through Hydra's multirun and the launcher its overrides chose."""
    from conncbf.pipeline.hydra_app import PARENT_ENV, call_hydra

    argv = ["--multirun", *[o for o in plan.overrides if not o.startswith("output.root=")],
            f"output.root={plan.root}", f"output.sweep_id={plan.sweep_id}"]
    if plan.launcher == "joblib" and not any(o.startswith("hydra.launcher.n_jobs=") for o in plan.overrides):
        argv.append(f"hydra.launcher.n_jobs={plan.n_jobs}")
    os.environ[PARENT_ENV] = str(os.getpid())  # launcher workers exit when this process is gone
    call_hydra(argv)


def _launch_forked(plan: SweepPlan, todo: list[Job], results: dict[str, RunResult]) -> None:
    """Each job in a forked child, at most ``plan.n_jobs`` at a time; each child's end recorded
    (:func:`_reap`). On an exception here (SIGINT/SIGTERM) the children are stopped and reaped."""
    import sys

    if any(OmegaConf.select(j.cfg, "estimator.kind", default="exact") != "exact" for j in todo):
        from conncbf.core import estimation

        estimation.compile_rounds()  # once here: every forked child inherits the compiled kernels
    from conncbf.pipeline.manifest import git_state, versions

    git_state(), versions()  # read once here (a git call, package metadata): the children inherit them
    # the copies: those of a complete run now, the others once their source's process has ended
    waiting: dict[str, list[Job]] = {}
    ready: list[Job] = []
    for j in plan.jobs:
        if j.todo and j.same_as is not None:
            (waiting.setdefault(j.same_as.run, []) if j.same_as.todo else ready).append(j)
    _copy_jobs(plan, ready, results)
    queue = list(todo)
    running: dict[int, tuple[Job, int]] = {}
    parent = os.getpid()
    try:
        while queue or running:
            while queue and len(running) < plan.n_jobs:
                job = queue.pop(0)
                r, w = os.pipe()
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:  # the child: never returns
                    os.close(r)
                    _child(job, w, parent)
                os.close(w)
                running[pid] = (job, r)
            # block until a child ends (no polling: the next job starts the moment a slot is
            # free); a signal (SIGINT, SIGTERM: _signals_raise) interrupts the wait
            pid, status = os.waitpid(-1, 0)
            if pid in running:
                job, r = running.pop(pid)
                results[job.run] = _reap(job, status, _read_all(r))
                _copy_jobs(plan, waiting.pop(job.run, []), results)
    finally:
        for pid in running:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        for pid, (_, r) in running.items():
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)
            os.close(r)


def _read_all(fd: int) -> bytes:
    chunks = []
    while chunk := os.read(fd, 65536):
        chunks.append(chunk)
    os.close(fd)
    return b"".join(chunks)


def _child(job: Job, w: int, parent: int) -> None:
    """Run ``job`` (in a forked child); write ``{"status", "error"}`` to ``w``; exit."""
    code = 0
    try:
        for s in (signal.SIGINT, signal.SIGTERM):  # die at once, as any process would
            signal.signal(s, signal.SIG_DFL)
        from conncbf.pipeline.hydra_app import watch_parent
        from conncbf.pipeline.runner import execute

        watch_parent(parent)
        m = execute(job.cfg, job.run_dir, job.run_id, job.overrides, spec=job.spec, save_config=True)
        res = {"status": m.get("status"), "error": m.get("error")}
    except BaseException as e:  # a child reports everything and exits
        res, code = {"status": "failed", "error": f"{type(e).__name__}: {e}"[:4000]}, 1
    try:
        os.write(w, json.dumps(res, default=str)[:60000].encode())
    finally:
        os._exit(code)


def _reap(job: Job, status: int, data: bytes) -> RunResult:
    """The result of a child that ended with wait ``status``, having written ``data``. A child that
    died without a word (a signal, ``os._exit``) gets its run recorded ``failed`` with the cause."""
    from conncbf.pipeline.runner import mark_failed

    try:
        res = json.loads(data) if data else None
    except ValueError:
        res = None
    if isinstance(res, dict) and res.get("status"):
        err = res.get("error")
        if res["status"] == "locked" and err and " is in use by " in err:  # the holder, not the folder again
            err = "in use by " + err.split(" is in use by ", 1)[1]
        return RunResult(job.run, str(res["status"]), err)
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        name = signal.Signals(sig).name if sig in signal.Signals._value2member_map_ else f"signal {sig}"
        why = f"the run's process was killed by {name}" + (" (out of memory?)" if sig == signal.SIGKILL else "")
    else:
        why = f"the run's process exited with code {os.waitstatus_to_exitcode(status)} before recording its end"
    mark_failed(job.cfg, job.run_dir, job.run_id, job.overrides, why)
    return RunResult(job.run, "failed", why)


# --------------------------------------------------------------------------------- single run


def run_single(overrides: list[str], say: Callable[[str], None] = print,
               progress: Callable[[int, int], None] | None = None) -> tuple[dict, Path]:
    """``conncbf run``: compose and check once, then run in this process; ``(manifest, run folder)``.

    The manifest is the run's own, or the failure recorded for it when the run could not start
    (its folder or lock could not be made, the disk was full...). A run estimated above a few
    minutes says its estimate first; ``progress(k, n_steps)`` is called after each step."""
    from conncbf.pipeline.build import build, config_warnings
    from conncbf.pipeline.config import config_hash
    from conncbf.pipeline.manifest import new_id
    from conncbf.pipeline.preflight import estimate_line
    from conncbf.pipeline.runner import execute

    check_sweep_overrides(overrides)
    ((cfg, _),) = _compose([list(overrides)])
    root = resolve_root([cfg])
    run_id = new_id()
    cfg.output.root, cfg.output.run_id = str(root), run_id
    h = config_hash(cfg)  # resolves every value: a missing ${oc.env:...} is named here
    spec = build(cfg)
    job = Job(list(overrides), run_id, root / run_id, run_id, cfg, h, spec=spec)
    _check_paths(root, None, [job])
    for w in config_warnings(spec):
        say("warning: " + w)
    line = estimate_line(cfg)
    if line:
        say("note: " + line)
    m = execute(cfg, job.run_dir, run_id, job.overrides, spec=spec, save_config=True, progress=progress)
    return m, job.run_dir


__all__ = ["Interrupted", "Job", "RunResult", "SweepOutcome", "SweepPlan", "plan_sweep", "run_single", "run_sweep"]
