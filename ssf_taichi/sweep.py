"""Parameter sweeps: the cartesian product of swept scene parameters (x seeds) as independent
runs on dask.distributed (`python -m ssf_taichi sweep`).

Contract
  `parse_grid(["fill=0.2,0.33", "baffles=none,large"]) -> {"fill": ["0.2", "0.33"], ...}`
      (SSFInputError for an item without '=', an empty value list or a key given twice).
  `plan(scene, grid, fixed=None, seeds=1, first_seed=0) -> [RunSpec]`: every combination (keys in
      the order given, the last varying fastest), times seeds first_seed .. first_seed+seeds-1,
      each validated with the scene's own parameter checks before anything runs: a bad key or
      value raises SSFInputError naming it. `RunSpec.name` (the run's folder) is
      `key=value_..._seedS`.
  `run_sweep(scene, grid, fixed=None, seeds=1, rotations=None, duration_s=None, out_dir=None,
      scheduler=None, workers=None, frames=0, precision="f64", progress=True, log=print,
      options=None, first_seed=0, priority=None, extend=False, max_hours=None, deadline=None) -> dict`
      runs every RunSpec through `run.run_scene` into out_dir/runs/<name>/ (the usual outputs;
      `log.txt` with the run's log, `error.txt` with the traceback of a failed run), one Taichi
      CPU thread per run (run_scene(threads=1), and TI_CPU_MAX_NUM_THREADS=1 in the workers it
      starts; a worker process runs one run at a time, whatever its thread count). Where: a dask LocalCluster of `workers` processes
      (default: the CPU cores), or, given `scheduler` (an address such as tcp://host:8786), the
      workers of that running scheduler (they must import ssf_taichi and see out_dir).
      A run whose summary.json says `completed` with the same parameters (a parameter the scene
      gained since counts as the same when the sweep leaves it at its default), seed and run
      length is not run again (its row is read back: `skipped`); a run that stopped before its end (killed
      or interrupted) and left a checkpoint.npz of the same parameters and seed goes on from it
      (`run_scene(resume=True)`; runs write a checkpoint every 300 s of wall time by default);
      any other run (failed, missing, or stale) is run afresh, an earlier folder moved aside to
      `<name>.previous` (`.previous2`, ... when that exists: none is deleted). With
      `extend=True` a run of the same parameters and seed that is shorter than asked and left a
      checkpoint (finished or not) is taken on to the new length instead
      (`run_scene(resume=True, extend=True)`), one that is longer than asked counts as finished
      (extending never shortens a run), and so does one that its stop rule (`stop_when`) ended
      before the asked length, whatever length it was planned for. A failing
      run does not stop the others: its row says `failed` with the error. A run whose worker
      process dies is run again by dask; the retry finds its own try in the folder and reads it
      back, goes on from its checkpoint or starts afresh (`run_one`). `max_hours` (or an
      absolute `deadline`, time.time() seconds, which `run_sweeps(max_hours=...)` shares between
      sweeps): a wall-time limit for the sweep, e.g. a batch job's; runs under way then stop with
      a checkpoint (status 'interrupted'), runs not started by then are left (status 'not
      started', no folder), and the same call later goes on with both (`stopped_by_time(row)`).
      `options(params) -> dict` (optional, called in the driver with each run's typed parameters)
      gives extra run_scene arguments for that run: its own `rotations` / `duration_s`,
      `metrics_every_s`, `stop_when` (picklable: it runs on the worker; `HeldAbove` ends a run
      once a metric has stayed above a threshold for a while). `priority(params, seed) -> number`
      (optional): dask runs the higher numbers first (several sweeps on one scheduler share
      the queue, so a driver can run every case's first seed before any second seed). Runs
      are submitted in priority order: dask hands the first few straight to idle workers and
      queues the rest by priority, so runs of a sweep submitted later overtake every queued
      run but not the few already handed out).
      Returns dict(runs=[row, ...] in plan order, csv=Path, skipped=int, plots=[Path], out=Path).
  `run_sweeps(jobs, workers=None, scheduler=None) -> list[str]` runs several sweeps (each a dict
      of run_sweep keyword arguments, without `scheduler`) at once on one cluster (a LocalCluster
      of `workers` processes, or the given scheduler), so their runs share the queue and their
      priorities; returns the errors of sweeps that raised (the others still finish).
  Outputs in out_dir (default outputs/sweep-<scene>-<hash of the sweep's definition>, so the
  same command finds its earlier runs):
      sweep.csv   one row per run: run, the swept keys, seed, status, every scalar result of
                  summary.json `results` (nested dicts flattened as a.b), steps, wall_time_s (DEM
                  stepping), run_time_s (the whole run), error, folder;
      sweep.json  the sweep's definition and the same rows;
      plots/<result>_vs_<key>.png  each scalar result that varies over the runs against each
                  swept key: every run a point (seed scatter), the mean over seeds a line, one
                  colour per combination of the other swept keys.
  Progress: a rich bar over runs on a terminal (or with FORCE_PROGRESS), else one line per
  finished run; none with progress=False.
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import re
import shlex
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SSFInputError

FIXED_COLUMNS = ("run", "seed", "status")
TAIL_COLUMNS = ("steps", "wall_time_s", "run_time_s", "error", "folder")


@dataclass(frozen=True)
class RunSpec:
    name: str
    swept: dict            # key -> value text, as given
    params: dict           # fixed + swept overrides (text values), what run_scene receives
    seed: int
    resolved: dict = field(default_factory=dict, compare=False)   # typed, JSON-able
    defaults: dict = field(default_factory=dict, compare=False)   # the scene's defaults, JSON-able

    def same_parameters(self, old: dict) -> bool:
        """Whether a run folder's parameters (its summary.json) are this spec's; a parameter the
        scene gained since that run counts as equal when this spec leaves it at its default."""
        old = _jsonable(old or {})
        keys = set(old) | set(self.resolved)
        return all(old.get(k, self.defaults.get(k)) == self.resolved.get(k, self.defaults.get(k)) for k in keys)


def parse_grid(items) -> dict:
    grid: dict = {}
    for it in items or []:
        if "=" not in it:
            raise SSFInputError(f"--grid expects KEY=V1,V2,...; got {it!r}")
        k, v = it.split("=", 1)
        k = k.strip()
        vals = [s.strip() for s in v.split(",") if s.strip()]
        if not k or not vals:
            raise SSFInputError(f"--grid {it!r}: give a key and at least one value (KEY=V1,V2,...)")
        if k in grid:
            raise SSFInputError(f"--grid key {k!r} given twice; list all its values in one --grid")
        grid[k] = vals
    return grid


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", str(text))[:60]


def _jsonable(d: dict) -> dict:
    return json.loads(json.dumps(d, default=str))


def plan(scene_name: str, grid: dict, fixed: dict | None = None, seeds: int = 1, first_seed: int = 0) -> list:
    from .scene import load_scene, resolve_params
    scene = load_scene(scene_name)
    fixed = dict(fixed or {})
    if not int(seeds) >= 1:
        raise SSFInputError(f"--seeds must be >= 1; got {seeds}")
    clash = [k for k in grid if k in fixed]
    if clash:
        raise SSFInputError(f"parameter(s) {', '.join(clash)} both swept (--grid) and fixed (--set)")
    keys = list(grid)
    defaults = _jsonable({p.name: p.default for p in scene.PARAMS})
    specs = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        swept = dict(zip(keys, combo))
        params = {**fixed, **swept}
        resolved = _jsonable(resolve_params(scene, params))   # raises SSFInputError naming the key
        for seed in range(int(first_seed), int(first_seed) + int(seeds)):
            name = "_".join([f"{k}={_safe(v)}" for k, v in swept.items()] + [f"seed{seed}"])
            specs.append(RunSpec(name, swept, params, seed, resolved, defaults))
    return specs


# ---------------------------------------------------------------- the task (on a worker)

class HeldAbove:
    """A picklable `stop_when` for run_scene: True once metrics column `column` has been >=
    `threshold` in every sample over the last `rotations` drum rotations (or `seconds`)."""

    def __init__(self, column: str = "entropy", threshold: float = 0.9, rotations: float | None = 0.25,
                 seconds: float | None = None):
        self.column, self.threshold, self.rotations, self.seconds = column, float(threshold), rotations, seconds
        self.since = None

    def __call__(self, row: dict) -> bool:
        v = row.get(self.column)
        use_rot = self.rotations is not None and isinstance(row.get("rotations"), (int, float))
        x = row["rotations"] if use_rot else row.get("time_s", 0.0)
        span = self.rotations if use_rot else (self.seconds or 0.0)
        if not (isinstance(v, (int, float)) and v >= self.threshold):
            self.since = None
            return False
        if self.since is None:
            self.since = x
        return x - self.since >= span - 1e-12


_RUN_LOCK = threading.Lock()   # Taichi is one runtime per process: one run at a time


def _command(scene, params, seed, rotations, duration_s, out, frames, precision) -> list:
    cmd = ["python", "-m", "ssf_taichi", "scene", str(scene)]
    for k, v in params.items():
        cmd += ["--set", f"{k}={v}"]
    if rotations is not None:
        cmd += ["--rotations", repr(float(rotations))]
    if duration_s is not None:
        cmd += ["--duration", repr(float(duration_s))]
    cmd += ["--seed", str(seed), "--out", str(out), "--frames", str(frames), "--precision", precision,
            "--no-progress"]
    if not frames:
        cmd += ["--movie", "none"]
    return cmd


def _retry(out: Path, command: str) -> str | None:
    """What a run asked for in `out` finds there: None (nothing, or another run's folder, which
    run_scene then refuses) or, where the folder holds this very run (the same command line),
    dask's retry of a task whose worker died (killed, out of memory; the sweep set stale folders
    aside before submitting): 'completed' (the worker died after the run), 'resume' (a
    checkpoint of a run under way) or 'afresh' (no checkpoint: start over its outputs)."""
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if s.get("command") != command:
        return None
    if s.get("status") == "completed":
        return "completed"
    if (out / "checkpoint.npz").is_file() and s.get("status") in ("running", "interrupted"):
        return "resume"
    return "afresh"


def run_one(scene, params, seed, rotations, duration_s, out, frames=0, precision="f64", extra=None,
            resume=False, deadline=None) -> dict:
    """One run of the sweep (executed on a dask worker); never raises for a failed run. `extra`:
    more run_scene keyword arguments (metrics_every_s, stop_when, checkpoint_every_s). `resume`:
    continue the run in `out` from its checkpoint (a run killed or interrupted earlier).
    `deadline` (time.time() seconds): the sweep's wall-time limit; a run that would start after
    it is not started (status 'not started', its folder untouched), one under way stops there
    with a checkpoint (run_scene's max_wall_s; status 'interrupted'). A folder that already
    holds this very run (the same command line) without `resume` is dask's retry after the
    worker died (`_retry`): a completed run is read back, one under way goes on from its
    checkpoint, one without a checkpoint starts afresh."""
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    # one CPU thread per run, passed to the run (not set in os.environ: a sweep run in-process
    # must not leave the caller's later Taichi runtimes with one thread)
    kw = {"threads": 1, **(extra or {})}
    out = Path(out)
    t0 = time.perf_counter()
    with _RUN_LOCK:
        if deadline is not None:   # asked once the run holds the process (runs queue on the lock)
            left = float(deadline) - time.time()
            if left <= 0:
                return dict(status=NOT_STARTED, results={}, error="the sweep's wall-time limit "
                            "(--max-hours) was reached before this run started; the same command starts it")
            kw["max_wall_s"] = min(left, 1e9)
        # summary.json's `command`: the equivalent single run, re-runnable as written
        argv = [shlex.quote(a) for a in _command(scene, params, seed, rotations, duration_s, out,
                                                 frames, precision)]
        retry = None if resume else _retry(out, " ".join(argv))
        if retry == "completed":
            return row_from_folder(out)
        if retry == "resume":
            resume = True
        elif retry == "afresh":
            kw["overwrite"] = True
        out.mkdir(parents=True, exist_ok=True)
        saved, sys.argv = sys.argv, argv
        err = None
        with open(out / "log.txt", "a") as logf:
            def log(s):
                logf.write(str(s) + "\n")
                logf.flush()
            try:
                from .run import run_scene
                if retry:
                    log("this run's worker stopped before the run ended; "
                        + ("going on from its checkpoint" if resume else "starting it afresh"))
                if resume:
                    log(f"resuming from {out / 'checkpoint.npz'}")
                    run_scene(scene, params, rotations=rotations, duration_s=duration_s, out_dir=out,
                              progress=False, log=log, resume=True, **kw)
                else:
                    run_scene(scene, params, rotations=rotations, duration_s=duration_s, out_dir=out,
                              frames=frames, movie="gif" if frames else "none", precision=precision,
                              seed=seed, progress=False, log=log, **kw)
            except BaseException as e:  # noqa: BLE001 - recorded in the row; the sweep goes on
                err = f"{type(e).__name__}: {e}"
                (out / "error.txt").write_text(traceback.format_exc())
            finally:
                sys.argv = saved
    row = row_from_folder(out)
    if err is not None:
        row["status"] = "interrupted" if row.get("status") == "interrupted" else "failed"
        row["error"] = err
    if row.get("run_time_s") is None:
        row["run_time_s"] = time.perf_counter() - t0
    return row


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, bool):
            out[key] = int(v)
        elif isinstance(v, (int, float)) or v is None:
            out[key] = v
    return out


#: sweep row status of a run that the sweep's wall-time limit kept from starting
NOT_STARTED = "not started"


def stopped_by_time(row: dict) -> bool:
    """Whether a sweep row is a run that the sweep's wall-time limit stopped or kept from starting
    (the same command continues it)."""
    return row.get("status") == NOT_STARTED or (row.get("status") == "interrupted"
                                                 and "WallTimeLimit" in str(row.get("error")))


def row_from_folder(out) -> dict:
    """Status, scalar results and times of a run folder (its summary.json; status 'missing')."""
    f = Path(out) / "summary.json"
    try:
        s = json.loads(f.read_text())
    except (OSError, ValueError):
        return dict(status="missing", results={})
    return dict(status=s.get("status"), error=s.get("error"), results=_flatten(s.get("results") or {}),
                steps=s.get("steps"), wall_time_s=s.get("wall_time_s"), run_time_s=s.get("total_time_s"),
                summary_check=dict(seed=s.get("seed"), duration_s=s.get("duration_s"),
                                   parameters={k: (v.get("value") if isinstance(v, dict) else v)
                                               for k, v in (s.get("parameters") or {}).items()}))


# ---------------------------------------------------------------- the driver

def _length_order(s: dict, rotations, duration_s) -> int | None:
    """-1, 0, 1: the run of summary `s` is shorter than, as long as, longer than asked (None:
    the length was not asked for or the run has none in that unit)."""
    for have, want in ((s.get("duration_s"), duration_s), (s.get("rotations"), rotations)):
        if want is not None:
            if have is None:
                return None
            return 0 if math.isclose(have, want, rel_tol=1e-9) else (-1 if have < want else 1)
    return None


def _same_run(folder: Path, spec: RunSpec, statuses) -> tuple[dict, dict] | None:
    """(row, summary) of the run in `folder` when its status is one of `statuses` and it has
    this spec's seed and parameters; else None."""
    row = row_from_folder(folder)
    if row["status"] not in statuses:
        return None
    chk = row.get("summary_check", {})
    if chk.get("seed") != spec.seed or not spec.same_parameters(chk.get("parameters")):
        return None
    return row, json.loads((folder / "summary.json").read_text())


def _finished(folder: Path, spec: RunSpec, rotations, duration_s, extend: bool = False) -> dict | None:
    found = _same_run(folder, spec, ("completed",))
    if found is None:
        return None
    row, s = found
    order = _length_order(s, rotations, duration_s)
    if order == 0 or (rotations is None and duration_s is None):
        return row
    if extend and order == 1:   # longer than asked: extending never shortens a run
        return row
    if extend and s.get("stopped_early") and _length_order(_reached(s), rotations, duration_s) in (-1, 0):
        return row   # its stop rule ended it inside the asked length: the same run, whatever its own length
    return None


def _reached(s: dict) -> dict:
    """The length a finished run reached (duration and rotations), as _length_order reads it."""
    t = s.get("simulated_time_s")
    rot = s["rotations"] * t / s["duration_s"] if (s.get("rotations") and s.get("duration_s") and t is not None) else None
    return dict(duration_s=t, rotations=rot)


def _extendable(folder: Path, spec: RunSpec, rotations, duration_s) -> bool:
    """Whether the run in `folder` (same seed and parameters, finished or not) is shorter than
    asked and left a checkpoint to go on from."""
    found = (folder / "checkpoint.npz").is_file() and _same_run(folder, spec, ("completed", "running", "interrupted"))
    return bool(found) and _length_order(found[1], rotations, duration_s) == -1


def _resumable(folder: Path, spec: RunSpec) -> bool:
    """Whether the run in `folder` stopped before its end (killed: status 'running'; stopped by a
    signal: 'interrupted') with a checkpoint of this spec (same seed and parameters) to go on from."""
    return (folder / "checkpoint.npz").is_file() and _same_run(folder, spec, ("running", "interrupted")) is not None


def set_aside(name: str) -> bool:
    """Whether a folder name is a run moved aside (<name>.previous, .previous2, ...)."""
    return re.search(r"\.previous\d*$", name) is not None


def _set_aside(runs_dir: Path, name: str) -> Path:
    """Move a run folder out of the way as <name>.previous (then .previous2, ...: an earlier one
    is never deleted)."""
    k, old = 1, runs_dir / f"{name}.previous"
    while old.exists():
        k += 1
        old = runs_dir / f"{name}.previous{k}"
    (runs_dir / name).rename(old)
    return old


def default_out_dir(scene: str, grid, fixed, seeds, rotations, duration_s) -> Path:
    key = json.dumps(dict(grid=grid, fixed=fixed, seeds=seeds, rotations=rotations, duration_s=duration_s),
                     sort_keys=True)
    return Path("outputs") / f"sweep-{Path(str(scene)).stem}-{hashlib.sha1(key.encode()).hexdigest()[:8]}"


class _Bar:
    def __init__(self, total: int, enabled: bool, done: int = 0):
        self.enabled, self.total, self.done, self.failed = enabled, total, done, 0
        self._rich = None
        if enabled and (sys.stderr.isatty() or os.environ.get("FORCE_PROGRESS")):
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn
            self._rich = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TextColumn("ETA"),
                                  TimeRemainingColumn())
            self._rich.start()
            self._task = self._rich.add_task("runs", total=total, completed=done, info="")

    def update(self, row: dict):
        self.done += 1
        self.failed += row["status"] != "completed" and not stopped_by_time(row)
        if self._rich is not None:
            self._rich.update(self._task, completed=self.done,
                              info=f"{self.failed} failed" if self.failed else "")
        elif self.enabled:
            t = row.get("run_time_s")
            print(f"  [{self.done}/{self.total}] {row['run']}: {row['status']}"
                  + (f" in {t:.0f} s" if isinstance(t, (int, float)) else "")
                  + (f" ({row.get('error')})" if row["status"] != "completed" else ""),
                  file=sys.stderr, flush=True)

    def close(self):
        if self._rich is not None:
            self._rich.stop()
            self._rich = None


def _client(scheduler, workers):
    import logging

    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=int(n), threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, env={"TI_CPU_MAX_NUM_THREADS": "1",
                                                            "ENABLE_TAICHI_HEADER_PRINT": "0"})
    return Client(cluster), cluster


def _deadline(max_hours, deadline=None):
    """The earlier of `deadline` (time.time() seconds) and `max_hours` from now (None: no limit);
    SSFInputError for a max_hours that is not a number of hours > 0 or a deadline that is not finite."""
    if max_hours is not None:
        if not (isinstance(max_hours, (int, float)) and math.isfinite(max_hours) and max_hours > 0):
            raise SSFInputError(f"--max-hours must be a number of hours > 0; got {max_hours!r}")
        end = time.time() + 3600.0 * max_hours
        deadline = end if deadline is None else min(deadline, end)
    if deadline is not None and not (isinstance(deadline, (int, float)) and math.isfinite(deadline)):
        raise SSFInputError(f"deadline must be a finite time.time() value in seconds; got {deadline!r}")
    return deadline


def run_sweeps(jobs: list, workers: int | None = None, scheduler: str | None = None,
               max_hours: float | None = None) -> list:
    """Several sweeps (run_sweep keyword dicts) on one cluster; `max_hours`: one wall-time limit
    for all of them (run_sweep's), from this call."""
    if max_hours is not None:
        jobs = [dict(j, deadline=_deadline(max_hours, j.get("deadline"))) for j in jobs]
    client, cluster = (None, None)
    address = scheduler
    if address is None:
        client, cluster = _client(None, workers)
        address = cluster.scheduler_address
    errors = []

    def one(job):
        try:
            run_sweep(**dict(job, scheduler=address))
        except Exception as e:  # noqa: BLE001 - report, let the other sweeps finish
            errors.append(f"{job.get('out_dir')}: {type(e).__name__}: {e}")

    threads = [threading.Thread(target=one, args=(j,), daemon=True) for j in jobs]
    try:
        for t in threads:    # submitted in order, so equal priorities keep that order too
            t.start()
            time.sleep(1.0)
        for t in threads:
            t.join()
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return errors


def run_sweep(scene: str, grid: dict, fixed: dict | None = None, seeds: int = 1, rotations: float | None = None,
              duration_s: float | None = None, out_dir=None, scheduler: str | None = None,
              workers: int | None = None, frames: int = 0, precision: str = "f64", progress: bool = True,
              log=print, options=None, first_seed: int = 0, priority=None, extend: bool = False,
              max_hours: float | None = None, deadline: float | None = None) -> dict:
    """Run every combination of `grid` x `seeds` (see the module docstring). `max_hours`: wall-time
    limit of the whole sweep from this call (or `deadline`, in time.time() seconds, shared by
    several sweeps): runs under way then stop with a checkpoint, runs not yet started are left
    (status 'not started'), and the same call later goes on with both."""
    if rotations is not None and duration_s is not None:
        raise SSFInputError("give either --rotations or --duration, not both")
    if workers is not None and workers < 1:
        raise SSFInputError(f"--workers must be >= 1; got {workers}")
    deadline = _deadline(max_hours, deadline)
    fixed = dict(fixed or {})
    specs = plan(scene, grid, fixed, seeds, first_seed)
    out = Path(out_dir) if out_dir else default_out_dir(scene, grid, fixed, seeds, rotations, duration_s)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    definition = dict(scene=str(scene), grid=grid, fixed=fixed, seeds=int(seeds), first_seed=int(first_seed),
                      rotations=rotations,
                      duration_s=duration_s, frames=frames, precision=precision,
                      command=" ".join(shlex.quote(a) for a in
                                       ["python", "-m", "ssf_taichi", "sweep", str(scene)]
                                       + [f"--grid={k}={','.join(v)}" for k, v in grid.items()]
                                       + [f"--set={k}={v}" for k, v in fixed.items()]
                                       + ["--seeds", str(seeds)]
                                       + (["--rotations", repr(rotations)] if rotations is not None else [])
                                       + (["--duration", repr(duration_s)] if duration_s is not None else [])
                                       + ["--out", str(out)]))
    rows: dict = {}
    todo = []
    extra = {}
    for sp in specs:
        o = dict(options(sp.resolved) or {}) if options is not None else {}
        rot, dur = rotations, duration_s
        if "rotations" in o or "duration_s" in o:   # this run's own length
            rot, dur = o.pop("rotations", None), o.pop("duration_s", None)
        extra[sp.name] = (rot, dur, o)
        folder = runs_dir / sp.name
        prev = _finished(folder, sp, rot, dur, extend)
        if prev is not None:
            rows[sp.name] = _row(sp, prev, folder, skipped=True)
        else:
            todo.append(sp)
    skipped = len(rows)
    log(f"sweep {scene}: {len(specs)} runs ({len(grid)} swept keys x {seeds} seeds), {skipped} finished "
        f"earlier, {len(todo)} to run -> {out}")
    bar = _Bar(len(specs), progress, done=skipped)
    client = cluster = None
    try:
        if todo:
            from distributed import as_completed
            longer = ({sp.name for sp in todo if _extendable(runs_dir / sp.name, sp, *extra[sp.name][:2])}
                      if extend else set())
            for name in longer:
                extra[name][2]["extend"] = True
            resume = longer | {sp.name for sp in todo if _resumable(runs_dir / sp.name, sp)}
            if longer:
                log(f"  {len(longer)} runs are extended to the new length: {', '.join(sorted(longer))}")
            if resume - longer:
                log(f"  {len(resume - longer)} runs go on from their checkpoints: "
                    f"{', '.join(sorted(resume - longer))}")
            for sp in todo:
                folder = runs_dir / sp.name
                if folder.exists() and sp.name not in resume:   # failed or stale: keep it beside, start afresh
                    _set_aside(runs_dir, sp.name)
            client, cluster = _client(scheduler, workers)
            if priority is not None:   # the first runs reach idle workers before dask queues the rest
                todo = sorted(todo, key=lambda sp: -priority(sp.resolved, sp.seed))
            futs = {client.submit(run_one, scene, sp.params, sp.seed, extra[sp.name][0], extra[sp.name][1],
                                  str((runs_dir / sp.name).resolve()), frames, precision, extra[sp.name][2],
                                  sp.name in resume, deadline, pure=False,
                                  priority=0 if priority is None else priority(sp.resolved, sp.seed),
                                  key=f"ssf-run-{_safe(sp.name)}-{time.time_ns()}"): sp
                    for sp in todo}
            for fut in as_completed(futs):
                sp = futs[fut]
                try:
                    res = fut.result()
                except Exception as e:  # noqa: BLE001 - a lost worker, an unpicklable error
                    res = dict(status="failed", error=f"{type(e).__name__}: {e}", results={})
                rows[sp.name] = _row(sp, res, runs_dir / sp.name)
                bar.update(rows[sp.name])
                _write_table(out, definition, specs, rows, grid)   # as the sweep goes
    finally:
        bar.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        table = _write_table(out, definition, specs, rows, grid)
    plots = write_plots(out, table, list(grid))
    return dict(runs=table, csv=out / "sweep.csv", skipped=skipped, plots=plots, out=out)


def _row(sp: RunSpec, res: dict, folder: Path, skipped: bool = False) -> dict:
    row = dict(run=sp.name, **{k: v for k, v in sp.swept.items()}, seed=sp.seed, status=res.get("status"))
    row.update(res.get("results") or {})
    row.update(steps=res.get("steps"), wall_time_s=res.get("wall_time_s"), run_time_s=res.get("run_time_s"),
               error=res.get("error") if res.get("status") != "completed" else None,
               folder=str(Path("runs") / sp.name))
    row["_skipped"] = skipped
    return row


def _write_table(out: Path, definition: dict, specs, rows: dict, grid: dict) -> list:
    table = [rows[sp.name] for sp in specs if sp.name in rows]
    result_cols = sorted({k for r in table for k in r} - set(FIXED_COLUMNS) - set(TAIL_COLUMNS) - set(grid)
                         - {"_skipped"})
    cols = ["run", *grid, "seed", "status", *result_cols, *TAIL_COLUMNS]
    tmp = out / "sweep.csv.part"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in table:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    os.replace(tmp, out / "sweep.csv")
    (out / "sweep.json").write_text(json.dumps(dict(definition, runs=[{k: v for k, v in r.items() if k != "_skipped"}
                                                                       for r in table]), indent=1, default=str))
    return table


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def write_plots(out: Path, table: list, keys: list) -> list:
    """plots/<result>_vs_<key>.png for every numeric result that varies over the completed runs."""
    ok = [r for r in table if r.get("status") == "completed"]
    if not ok or not keys:
        return []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    skip = set(FIXED_COLUMNS) | set(TAIL_COLUMNS) | set(keys) | {"_skipped"}
    results = sorted({k for r in ok for k in r if k not in skip})
    pdir = out / "plots"
    pdir.mkdir(parents=True, exist_ok=True)
    written = []
    for res in results:
        vals = [_num(r.get(res)) for r in ok]
        fin = [v for v in vals if v is not None]
        if len(fin) < 2 or max(fin) == min(fin):
            continue
        for key in keys:
            xs_text = sorted({r[key] for r in ok}, key=lambda t: (_num(t) is None, _num(t) or 0.0, str(t)))
            numeric = all(_num(t) is not None for t in xs_text)
            xpos = {t: (_num(t) if numeric else i) for i, t in enumerate(xs_text)}
            others = [k for k in keys if k != key]
            groups: dict = {}
            for r, v in zip(ok, vals):
                if v is not None:
                    groups.setdefault(tuple(r[k] for k in others), []).append((xpos[r[key]], v))
            fig, ax = plt.subplots(figsize=(5.5, 3.8))
            for gi, (g, pts) in enumerate(sorted(groups.items())):
                col = f"C{gi % 10}"
                label = ", ".join(f"{k}={v}" for k, v in zip(others, g)) or None
                px, py = zip(*pts)
                ax.scatter(px, py, s=14, color=col, alpha=0.6, label=None)
                means = {}
                for a, b in pts:
                    means.setdefault(a, []).append(b)
                mx = sorted(means)
                ax.plot(mx, [sum(means[a]) / len(means[a]) for a in mx], "-", color=col, label=label)
            if not numeric:
                ax.set_xticks(range(len(xs_text)))
                ax.set_xticklabels(xs_text)
            ax.set_xlabel(key)
            ax.set_ylabel(res)
            ax.set_title(f"{res} vs {key} (points: runs/seeds; line: mean over seeds)", fontsize=8)
            ax.grid(alpha=0.3)
            if len(groups) > 1:
                ax.legend(fontsize=7)
            fig.tight_layout()
            path = pdir / f"{_safe(res)}_vs_{_safe(key)}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            written.append(path)
    return written
