"""Run driver: scene -> model -> simulation -> analysis and outputs (data flows one way).

Contract: `run_scene(name, overrides, ...)` checks every input (arguments: type, finiteness,
range; scene parameters; input files; the output folder: must hold no previous run unless
`overwrite` (replaced once the new run is ready to start) or `resume`, and must be writable)
before anything is compiled or allocated, then builds
the scene, refuses a run without grains (unless the scene sets ALLOW_EMPTY = True) or one whose
memory estimate (resources.py) does not fit the machine, prints the run plan (grains, dt,
steps, memory, DEM time) and runs the scene for the requested rotations or duration, writing
the output contract (see io/output.py) as it goes. Refusals are SSFInputError (one line naming
the input, the value and what is allowed).
Stops: on a SimulationError the outputs written so far are flushed, summary.json records status
'failed' and the error, and the error is re-raised; SIGINT and SIGTERM (errors.RunInterrupted)
likewise give status 'interrupted', with plots and movie made from what exists, and a signal
during the time loop first lets the current launch of steps end (at most the guards' interval,
200 steps) and writes a checkpoint there (a second signal stops at once); `max_wall_s` (the
CLI's --max-hours) stops the run the same way once that much wall time has passed since the
call (errors.WallTimeLimit, exit status 75; refused without checkpoints); any other exception
is recorded as 'failed' and re-raised.
Checkpoints: every `checkpoint_every_s` seconds of wall time (default DEFAULT_CHECKPOINT_S, or
the resumed run's; 0 = never) and at the end, the
complete state goes to checkpoint.npz (checkpoint.py); `resume=True` continues the run in
`out_dir` from it with the settings it was started with (scene, parameters, run length, seed,
dt, precision, frames; overrides or a run length given with it must agree), appending to the
same metrics.csv, frames and summary.json, so that the outputs equal those of an uninterrupted
run; a checkpoint that cannot be restored (another code version) is refused naming --resume,
and the folder is left resumable as it was. Every resume keeps the run's own metrics and frame
cadence (steps between samples, from the checkpoint). `extend=True` with `resume` continues a
run, finished or not, to a longer length (`rotations` or `duration_s`, the new total, longer
than the run's own) at that cadence, so the outputs equal those of a run started with the
longer length at the same metrics interval and frame spacing (the extra sample a finished run
took at its end, off the cadence, is dropped); if its checkpoint cannot be restored, summary.json
and metrics.csv are put back as they were. Returns the summary dict.
"""
from __future__ import annotations

import json
import math
import os
import platform
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from . import __version__, runtime, validate
from .errors import RunInterrupted, SSFInputError, WallTimeLimit
from .io.output import RunWriter, clean_run_dir, default_out_dir, prepare_out_dir, remove_created
from .scene import Context, load_scene, resolve_params
from .progress import RunProgress
from .schedule import EverySteps

#: default wall time between checkpoints (s)
DEFAULT_CHECKPOINT_S = 300.0
#: the entropy of mixing is not meaningful with fewer occupied cells or grains per cell
ENTROPY_MIN_CELLS = 8
ENTROPY_MIN_PER_CELL = 10
#: longest run accepted: 1e9 s of simulated time (30 years), 1e7 rotations
MAX_DURATION_S = 1e9
MAX_ROTATIONS = 1e7
#: largest step count of one kernel launch (an i32 kernel argument)
MAX_CHUNK_STEPS = 2 ** 31 - 1


def _versions() -> dict:
    import taichi as ti
    out = dict(ssf_taichi=__version__, python=platform.python_version(), numpy=np.__version__,
               taichi=".".join(map(str, ti.__version__)))
    return out


class _StopSignals:
    """SIGINT/SIGTERM -> RunInterrupted while armed (main thread only); while disarmed (the
    clean-up after a run) a signal is only recorded, so that the outputs are completed. While
    `deferred` (the time loop) the first signal is only recorded (`pending`): the Simulation
    stops after its current launch of steps and the loop raises there, where the state is whole
    and a checkpoint can be written; a second signal while pending raises at once (no
    checkpoint)."""

    def __init__(self):
        self.armed = True
        self.deferred = False
        self.pending = False
        self.received = None
        self._old = {}

    def _handle(self, signum, frame):
        if self.received is None:
            self.received = signum
        if self.armed and self.deferred and not self.pending:
            self.pending = True
            return
        if self.armed:
            self.armed = False
            raise RunInterrupted(signum)

    def raise_pending(self):
        """Raise the recorded signal (called between steps, where the state is whole)."""
        if self.pending and self.armed:
            self.armed = False
            raise RunInterrupted(self.received)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._old[sig] = signal.signal(sig, self._handle)
                except (ValueError, OSError):
                    pass
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _check_args(a: dict) -> dict:
    """Type, finiteness and range of every run_scene argument (validate.py)."""
    v = validate
    out = dict(a)
    out["scene_name"] = v.text("scene", a["scene_name"])
    if a["overrides"] is not None and not hasattr(a["overrides"], "items"):
        v.refuse("overrides", a["overrides"], "a dict of scene parameter name -> value")
    if a["rotations"] is not None and a["duration_s"] is not None:
        raise SSFInputError("rotations and duration are both given; allowed: either --rotations or "
                            "--duration, not both")
    out["rotations"] = v.real("rotations", a["rotations"], lo=0.0, hi=MAX_ROTATIONS, allow_none=True)
    out["duration_s"] = v.real("duration", a["duration_s"], lo=0.0, hi=MAX_DURATION_S, unit="s",
                               allow_none=True)
    if a["out_dir"] is not None:
        out["out_dir"] = v.text("out", a["out_dir"])
    out["frames"] = v.integer("frames", a["frames"], lo=0, hi=10 ** 6, allow_none=True)
    v.choice("movie", a["movie"], ("mp4", "gif", "none"))
    for k in ("live", "unsafe", "progress", "overwrite", "resume", "extend"):
        out[k] = v.flag(k, a[k])
    v.choice("arch", a["arch"], runtime.ARCHES)
    if a["arch"] == "cuda" and not runtime._has_nvidia():
        v.refuse("arch", "cuda", "cpu or auto on this machine (no NVIDIA device found)", "is not available")
    v.choice("precision", a["precision"], runtime.PRECISIONS)
    out["seed"] = v.integer("seed", a["seed"], lo=0, hi=2 ** 31 - 1)
    out["threads"] = v.integer("threads", a["threads"], lo=1, hi=4096, allow_none=True)
    out["dt"] = v.real("dt", a["dt"], lo=0.0, lo_open=True, unit="s", allow_none=True)
    out["metrics_every_s"] = v.real("metrics_every_s", a["metrics_every_s"], lo=0.0, lo_open=True,
                                    unit="s", allow_none=True)
    out["checkpoint_every_s"] = v.real("checkpoint_every", a["checkpoint_every_s"], lo=0.0, unit="s",
                                       allow_none=True)
    out["max_wall_s"] = v.real("max_wall_s", a["max_wall_s"], lo=0.0, lo_open=True, hi=1e9, unit="s",
                               allow_none=True)
    for k in ("stop_when", "log"):
        if a[k] is not None and not callable(a[k]):
            v.refuse(k, a[k], "a callable")
    if out["resume"] and out["overwrite"]:
        raise SSFInputError("--resume and --overwrite are both given; allowed: one of them")
    if out["resume"] and not out["out_dir"]:
        raise SSFInputError("--resume needs the run folder; allowed: --resume DIR (a folder holding "
                            "checkpoint.npz)")
    if out["extend"] and not (out["resume"] and (out["rotations"] is not None or out["duration_s"] is not None)):
        raise SSFInputError("--extend needs --resume DIR and the new total length; allowed: --resume DIR "
                            "--extend --rotations R (or --duration S), longer than the run's own")
    return out


def _resume_args(a: dict, meta: dict, scene) -> dict:
    """The arguments a resumed run continues with: the checkpoint's; what the caller gave
    explicitly (scene, overrides, run length) must agree with them."""
    st = meta["args"]
    if scene.NAME != st["scene"]:
        validate.refuse("scene", a["scene_name"], f"the checkpoint's scene {st['scene']!r}",
                        "does not match the resumed run")
    prms = {p.name: p for p in scene.PARAMS}
    for k, val in (a["overrides"] or {}).items():
        if k in prms and k in st["params"] and prms[k].parse(val) != st["params"][k]:
            validate.refuse(f"--set {k}", val, f"the resumed run's value {st['params'][k]!r} "
                            "(a resumed run keeps its parameters)", "differs from the checkpoint")
    if a["extend"]:
        if a["rotations"] is not None and not (st["rotations"] and a["rotations"] > st["rotations"] * (1 + 1e-9)):
            validate.refuse("rotations", a["rotations"], f"more than the run's own {st['rotations']} "
                            "(--extend lengthens a run)" if st["rotations"] else
                            "--duration SECONDS (the run was not given in rotations)", "is not longer")
        if a["duration_s"] is not None and not a["duration_s"] > st["duration_s"] * (1 + 1e-9):
            validate.refuse("duration", f"{a['duration_s']:g} s", f"more than the run's own "
                            f"{st['duration_s']:g} s (--extend lengthens a run)", "is not longer")
    else:
        if a["rotations"] is not None and not (st["rotations"] and math.isclose(a["rotations"], st["rotations"])):
            validate.refuse("rotations", a["rotations"], f"the resumed run's {st['rotations']} (or --extend "
                            "to lengthen it)", "differs from the checkpoint")
        if a["duration_s"] is not None and not math.isclose(a["duration_s"], st["duration_s"]):
            validate.refuse("duration", a["duration_s"], f"the resumed run's {st['duration_s']} s (or "
                            "--extend to lengthen it)", "differs from the checkpoint")
    out = dict(a)
    defaults = {p.name: p.default for p in scene.PARAMS}
    length = (dict(rotations=a["rotations"], duration_s=a["duration_s"]) if a["extend"]
              else dict(rotations=None, duration_s=st["duration_s"]))
    out.update(overrides={k: v for k, v in st["params"].items() if k not in defaults or v != defaults[k]},
               **length, frames=st["frames"], movie=st["movie"], arch=st["arch"],
               precision=st["precision"], seed=st["seed"], dt=st["dt"], unsafe=st["unsafe"],
               metrics_every_s=st["metrics_every_s"])
    if a["checkpoint_every_s"] is None:
        out["checkpoint_every_s"] = st.get("checkpoint_every_s")
    return out


def _early_rotation_check(scene, params, rotations):
    """--rotations on a drum at rest (rpm = 0) is refused before building; a scene without a
    turning drum is refused once built (Setup.omega)."""
    if rotations is None:
        return
    if any(p.name == "rpm" for p in scene.PARAMS) and params.get("rpm") == 0:
        validate.refuse("rotations", rotations, "--duration SECONDS for a drum at rest",
                        "needs a turning drum (rpm = 0)")


def running_elsewhere(samples: int = 5, wait_s: float = 0.01) -> int | None:
    """Threads running or ready to run on this machine besides the caller (Linux /proc/loadavg,
    the fewest over a few samples, so a passing spike does not count; None where unknown)."""
    seen = []
    for k in range(samples):
        try:
            with open("/proc/loadavg") as fh:
                seen.append(int(fh.read().split()[3].split("/")[0]) - 1)
        except (OSError, ValueError, IndexError):
            return None
        if k + 1 < samples:
            time.sleep(wait_s)
    return max(min(seen), 0)


def busy_cores_warning(kernel: str, threads: int, others: int | None, cores: int) -> str | None:
    """A warning when a partitioned run starts on cores that other processes keep busy: its
    threads meet at barriers every step, and one whose partner has been descheduled spins on its
    core (docs/model.md 1.7). `others`: threads running elsewhere (running_elsewhere)."""
    if kernel != "partitioned" or threads < 2 or others is None or others + threads <= cores:
        return None
    return (f"the CPU is busy ({others} other threads running on {cores} cores) and this run uses "
            f"{threads} threads: the partitioned kernel's threads wait for each other on shared "
            "cores, which can make it slower than one thread; give each run one thread "
            "(--threads 1) when several share the cores")


def _entropy_warning(setup) -> str | None:
    """A warning when the entropy grid has too few cells or too few grains per cell for the
    entropy of mixing to mean much (small N)."""
    ent = setup.analysis.get("entropy") if setup.analysis else None
    model = setup.model
    if not ent or model.n_grains == 0 or not ent.get("cell_size"):
        return None
    x, h = np.asarray(model.x, float), float(ent["cell_size"])
    if ent.get("n_slices"):
        yr = ent.get("axis_range") or (x[:, 1].min(), x[:, 1].max() + 1e-12)
        sl = np.clip(((x[:, 1] - yr[0]) / ((yr[1] - yr[0]) / ent["n_slices"])).astype(int), 0,
                     ent["n_slices"] - 1)
        idx = np.column_stack([np.floor((x[:, [0, 2]] - x[:, [0, 2]].min(0)) / h), sl])
    else:
        idx = np.floor((x - x.min(0)) / h)
    _, counts = np.unique(idx.astype(np.int64), axis=0, return_counts=True)
    cells, mean = len(counts), float(counts.mean())
    if cells >= ENTROPY_MIN_CELLS and mean >= ENTROPY_MIN_PER_CELL:
        return None
    from .analysis_run import random_mixture_level
    s_rand, _sd = random_mixture_level({"x": x, "tag": model.tag}, ent)
    return (f"entropy of mixing: {model.n_grains} grains fill {cells} cells of {h * 1e3:.3g} mm "
            f"({mean:.1f} grains per cell); with fewer than {ENTROPY_MIN_CELLS} cells of "
            f"{ENTROPY_MIN_PER_CELL} grains or more the entropy and the mixing time are not "
            f"meaningful as they stand: a random mixture of these grains reaches only S = {s_rand:.2f} "
            "on these cells (results: entropy_random_mixture), so read the curve against that level, "
            "or use more grains (n_particles)")


def _fmt_s(s: float) -> str:
    if s < 120:
        return f"{s:.3g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    return f"{s / 3600:.3g} h"


def _memory_check(scene, params, est: dict) -> dict:
    """Refuse a run that does not fit the machine, naming the parameter that drives it."""
    from . import resources
    names = [p.name for p in scene.PARAMS]
    drv = est["driver"]
    if drv == "grid":
        size = [k for k in ("diameter", "length", "width", "headroom", "cylinder_radius") if k in names]
        what = f"the cell grid ({est['grid_cells']:.3g} cells, {resources.gib(est['grid_bytes'])})"
        advice = f"reduce {' or '.join(size) if size else 'the size of the domain'}"
    elif drv == "trajectory":
        what = f"the stored trajectory ({resources.gib(est['trajectory_bytes'])})"
        store = [k for k in ("store_every", "store_trajectory") if k in names]
        advice = f"store positions less often ({' / '.join(store) or 'interval'}) or run shorter"
    else:
        what = f"{est['particles']} grains and {est['geometry_particles']} geometry particles"
        advice = ("reduce n_particles" if "n_particles" in names else "use fewer grains")
    return resources.check_fits(est["total_bytes"], what, advice)


def engine_counters(sim, start: tuple) -> dict:
    """What the engine did over this process's share of a run, from `start` = (step, list builds,
    reorderings[, list repairs]) when stepping began: steps, Verlet list builds (docs/model.md
    1.7; each costs a few steps, and a launch of the partitioned kernel ends at each), builds per
    1000 steps, repairs (a fast grain's own list redone instead of a build) and per 1000 steps,
    and memory reorderings (reorder.py). A resumed run counts from its resume (`from_step`)."""
    steps = sim.step_count - start[0]
    builds = int(sim.nl.builds[None]) - start[1]
    repairs = int(sim.nl.repairs[None]) - (start[3] if len(start) > 3 else 0)
    per = (lambda k: 1000.0 * k / steps) if steps > 0 else (lambda k: None)
    return dict(from_step=int(start[0]), steps=steps, neighbour_builds=builds,
                neighbour_builds_per_1000_steps=per(builds), neighbour_repairs=repairs,
                neighbour_repairs_per_1000_steps=per(repairs), reorders=sim.reorders - start[2])


def run_scene(scene_name: str, overrides: dict | None = None, rotations: float | None = None,
              duration_s: float | None = None, out_dir: str | Path | None = None,
              frames: int | None = None, movie: str = "mp4", live: bool = False,
              arch: str = "cpu", precision: str = runtime.DEFAULT_PRECISION, seed: int = 0,
              dt: float | None = None, unsafe: bool = False, progress: bool = True,
              metrics_every_s: float | None = None, stop_when=None, log=print,
              overwrite: bool = False, resume: bool = False, extend: bool = False,
              checkpoint_every_s: float | None = None, threads: int | None = None,
              max_wall_s: float | None = None) -> dict:
    """Run a scene; see the module docstring. `stop_when(row) -> bool` (optional) ends the run
    early after a metrics sample (e.g. once the entropy passes a threshold). `threads`: CPU
    threads (default: TI_CPU_MAX_NUM_THREADS, else every core). `max_wall_s`: wall-time limit
    (s, counted from this call): the run stops at the first launch of steps that ends past it,
    as on a stop signal (checkpoint, status 'interrupted', outputs completed), and raises
    errors.WallTimeLimit (CLI exit status 75)."""
    t_call = time.monotonic()
    a = _check_args(dict(scene_name=scene_name, overrides=overrides, rotations=rotations,
                         duration_s=duration_s, out_dir=out_dir, frames=frames, movie=movie,
                         live=live, arch=arch, precision=precision, seed=seed, dt=dt, unsafe=unsafe,
                         progress=progress, metrics_every_s=metrics_every_s, stop_when=stop_when,
                         log=log, overwrite=overwrite, resume=resume, extend=extend,
                         checkpoint_every_s=checkpoint_every_s, threads=threads,
                         max_wall_s=max_wall_s))
    ck = None
    scene = load_scene(a["scene_name"])
    if a["resume"]:
        from . import checkpoint
        prepare_out_dir(a["out_dir"], resume=True)
        for stale in Path(a["out_dir"]).glob(".*.tmp"):   # left by a kill while writing
            stale.unlink()
        ck = checkpoint.load(Path(a["out_dir"]) / checkpoint.FILE_NAME)
        try:
            done_before = json.loads((Path(a["out_dir"]) / "summary.json").read_text()).get("status")
        except (OSError, ValueError):
            done_before = None
        if (ck["meta"].get("status") == "completed" or done_before == "completed") and not a["extend"]:
            validate.refuse("--resume", a["out_dir"], "a run that was stopped before its end (or "
                            "--extend with a longer length)", "holds a completed run")
        a = _resume_args(a, ck["meta"], scene)
    if a["max_wall_s"] is not None and a["checkpoint_every_s"] == 0:
        raise SSFInputError(f"max_hours = {a['max_wall_s'] / 3600:g} h (max_wall_s = {a['max_wall_s']:g} s) "
                            "is given with checkpoint_every = 0; "
                            "allowed: a run that writes checkpoints (checkpoint_every > 0: the run goes on "
                            "from its checkpoint after the limit)")
    a["deadline"] = None if a["max_wall_s"] is None else t_call + a["max_wall_s"]
    params = resolve_params(scene, a["overrides"] or {})
    _early_rotation_check(scene, params, a["rotations"])
    concrete = runtime.resolve_arch(a["arch"])
    out = Path(a["out_dir"]) if a["out_dir"] else default_out_dir(scene.NAME)
    created = [] if a["resume"] else prepare_out_dir(out, overwrite=a["overwrite"])
    with _StopSignals() as stop:
        try:
            return _run(scene, params, a, concrete, out, created, ck, stop)
        finally:
            stop.armed = False


def _run(scene, params, a, concrete, out, created, ck, stop) -> dict:
    log, precision, seed, dt, unsafe = a["log"], a["precision"], a["seed"], a["dt"], a["unsafe"]
    rotations, duration_s, frames, live = a["rotations"], a["duration_s"], a["frames"], a["live"]
    stop_when = a["stop_when"]
    t_start = time.perf_counter()
    warnings_ = []
    try:   # until the run starts: a refusal or a stop leaves no folder behind
        runtime.init(concrete, precision, seed=seed, cpu_threads=a["threads"])
        ctx = Context(seed=seed, arch=concrete, precision=precision, dt=dt, unsafe=unsafe, log=log)
        t_setup = time.perf_counter()
        setup = scene.build(params, ctx)
        model = setup.model
        if model.n_grains == 0 and not getattr(scene, "ALLOW_EMPTY", False):
            src = [f"{k} = {params[k]!r}" for k in ("n_particles", "init_file", "particles")
                   if k in params and params[k] not in ("", None)]
            raise SSFInputError(f"scene {scene.NAME!r} built no grains ({', '.join(src) or 'its parameters'}); "
                                "allowed: at least one grain (a scene that may run empty sets ALLOW_EMPTY = True)")
        w = _entropy_warning(setup)
        if w:
            warnings_.append(w)

        default = getattr(scene, "DEFAULT_RUN", {"duration_s": 1.0})
        if callable(default):  # a scene whose default length depends on its parameters
            default = default(params)
        if rotations is None and duration_s is None:
            rotations = default.get("rotations")
            duration_s = default.get("duration_s")
        if rotations is not None:
            if not setup.omega:
                raise SSFInputError(f"rotations = {rotations:g} is not available: scene {scene.NAME!r} "
                                    "does not rotate; allowed: --duration SECONDS")
            duration_s = rotations * 2 * math.pi / abs(setup.omega)
        duration_s = validate.real("duration", duration_s, lo=0.0, hi=MAX_DURATION_S, unit="s")
        from . import resources
        from .material import choose_dt
        dt_est = choose_dt(model.material, dt, unsafe)[0]   # refuses an unsafe dt before allocating
        n_frames = frames if frames is not None else 60
        kernel = setup.sim_kwargs.get("kernel") or ("parallel" if concrete != "cpu" else "serial")
        est = resources.estimate(model, precision, kernel, duration_s, dt_est, n_frames,
                                 getattr(setup.view, "width_px", 480))
        est.update(_memory_check(scene, params, est))

        from .engine import Simulation
        sim = (setup.simulation or Simulation)(model, dt=dt, unsafe=unsafe, **setup.sim_kwargs)
        w = busy_cores_warning(sim.kernel, runtime.current()["threads"] or 1,
                               running_elsewhere() if sim.kernel == "partitioned" else None,
                               os.cpu_count() or 1)
        if w:
            warnings_.append(w)
        w = None if sim.frozen else runtime.f32_motion_warning(model.lo, model.hi, sim.dt)
        if w:
            warnings_.append(w)
        est.update(resources.dem_time(model.n_grains, model.n_geometry, est["steps"], sim.kernel,
                                      runtime.current()["threads"] or 1))   # the kernel chosen
        setup_s = time.perf_counter() - t_setup
        n_steps = int(round(duration_s / sim.dt))
        metrics_every_s = a["metrics_every_s"] or (duration_s / 100 if duration_s > 0 else 1.0)
        metric_every = max(1, int(round(metrics_every_s / sim.dt)))
        if metric_every > MAX_CHUNK_STEPS:
            validate.refuse("metrics interval", metrics_every_s,
                            f"at most {MAX_CHUNK_STEPS} steps ({MAX_CHUNK_STEPS * sim.dt:.3g} s) between "
                            "samples: a shorter duration or metrics_every_s", "is too long")
        frame_every = max(1, n_steps // max(n_frames - 1, 1)) if n_frames > 1 else n_steps + 1
        if ck is not None:
            st = ck["meta"]
            if a["extend"] and n_steps <= st["step"]:
                validate.refuse("extend", f"{duration_s:g} s", f"more than the {st['time_s']:g} s the run "
                                "has reached", "is not longer")
            if (n_steps if a["extend"] else st["n_steps"], st["particles"]) != (n_steps, sim.n):
                raise SSFInputError(f"--resume: the checkpoint's run ({st['particles']} grains, {st['n_steps']} "
                                    f"steps) does not match the rebuilt one ({sim.n} grains, {n_steps} steps); "
                                    "allowed: the same scene, parameters and code version")
            # the run's own cadence, kept by every resume: an extended run samples and draws
            # where it did before (and a later resume of it, too)
            metric_every = int(st["metric_every"])
            frame_every = int(st["frame_every"]) if st["frame_every"] <= st["n_steps"] else n_steps + 1
            if a["extend"]:
                n_frames = n_steps // frame_every + 1 if frame_every <= n_steps else n_frames
    except BaseException:
        remove_created(created)
        raise

    if a["overwrite"]:
        clean_run_dir(out)      # the previous run goes only now that the new one is ready
    # what the folder said before a resume (a finished run, for an extension): put back as it was
    # if the checkpoint then cannot be restored
    kept = {n: (out / n).read_bytes() for n in ("summary.json", "metrics.csv")
            if ck is not None and (out / n).is_file()}
    rows = list(ck["run_state"]["rows"]) if ck else None
    dropped_end_sample = False
    if ck is not None and a["extend"]:
        st = ck["meta"]
        # a finished run sampled once more at its end, off the cadence: the longer run does not
        dropped_end_sample = st["step"] == st["n_steps"] and st["n_steps"] % st["metric_every"] != 0
        if dropped_end_sample and rows:
            rows = rows[:-1]
    writer = RunWriter(out, rows=rows)
    from .io.movie import FrameWriter
    frames_w = FrameWriter(out, movie=a["movie"] if n_frames > 0 else "none")
    from .analysis_run import RunAnalysis
    analysis = RunAnalysis(setup, sim, writer)
    viewer = None
    if live:
        from .io.live import LiveView
        viewer = LiveView.try_open(f"ssf_taichi: {scene.NAME}", (setup.view.width_px, setup.view.width_px))
    live_state = None if not live else ("opened" if viewer is not None else "unavailable (headless)")
    ck_every = DEFAULT_CHECKPOINT_S if a["checkpoint_every_s"] is None else a["checkpoint_every_s"]

    summary = dict(scene=scene.NAME, scene_file=str(scene.PATH), status="running",
                   parameters={k: dict(value=v, unit=next(p.unit for p in scene.PARAMS if p.name == k))
                               for k, v in params.items()},
                   parameters_si=setup.parameters_si, arch=concrete, precision=precision, seed=seed,
                   particles=sim.n, geometry_particles=sim.ng,
                   modules=[m.name for m in model.modules],
                   dt_s=sim.dt, dt_source="user" if dt else "default", unsafe=unsafe,
                   dt_limits_s=sim.limits, material=model.material.as_dict(),
                   duration_s=duration_s, rotations=(duration_s * abs(setup.omega) / (2 * math.pi)
                                                     if setup.omega else None),
                   steps=0, wall_time_s=None, particle_steps_per_s=None, setup_time_s=setup_s,
                   kernel=sim.kernel, threads=runtime.current()["threads"], integrator=sim.integrator.name, live_window=live_state, versions=_versions(),
                   timing_note="wall_time_s counts DEM stepping only: JIT compilation (warm-up), "
                               "settling, sampling, rendering and writing are excluded; "
                               "particle_steps_per_s counts grains (geometry particles separately)",
                   command=" ".join(sys.argv),
                   resources=est, warnings=warnings_,
                   checkpoint_every_s=ck_every or None,
                   results=dict(setup.results))
    if ck is not None:
        entry = dict(from_step=int(ck["meta"]["step"]), from_time_s=ck["meta"]["time_s"],
                     from_wall_time_s=float(ck["run_state"]["t_wall"]))
        if a["extend"]:
            entry.update(extended_from_duration_s=ck["meta"]["args"]["duration_s"], extended_to_duration_s=duration_s)
        summary["resumed"] = list(ck["run_state"].get("resumed", [])) + [entry]
    writer.summary(summary)
    log(f"{scene.NAME}: {sim.n} grains, {sim.ng} geometry particles, dt = {sim.dt:.3g} s "
        f"({summary['dt_source']}; limit {sim.limits['dt_limit']:.3g} s), {n_steps} steps "
        f"({duration_s:.3g} s) -> {out}")
    log(f"  estimate: memory {resources.gib(est['total_bytes'])} ({est['grid_cells']:.3g} grid cells "
        f"{resources.gib(est['grid_bytes'])}, particles and lists "
        f"{resources.gib(est['state_bytes'] + est['neighbour_list_bytes'] + est['force_term_bytes'])}, "
        f"modules {resources.gib(est['module_bytes'] + est['trajectory_bytes'])}; "
        f"{resources.gib(est['available_bytes'] or 0)} available), DEM time ~{_fmt_s(est['dem_time_s'])}")
    for w in warnings_:
        log(f"warning: {w}")

    def sample_metrics(_sim=None):
        analysis.sample()

    def sample_frame(_sim=None):
        img = analysis.render()
        if n_frames > 0 and sim.step_count % frame_every == 0:
            frames_w.write(img)
        if viewer is not None:
            viewer.show(img)

    # writers fire on the simulation's schedule, between steps; their time is not DEM time
    writer_s = [0.0]

    def timed(fn):
        def act(sim_):
            t0 = time.perf_counter()
            fn()
            writer_s[0] += time.perf_counter() - t0
        return act

    t_wall = float(ck["run_state"]["t_wall"]) if ck else 0.0
    # the whole run's time across resumes (a checkpoint from before this was kept: its DEM
    # time stands in for the time before it)
    t_total0 = float(ck["run_state"].get("t_total", t_wall)) if ck else 0.0
    resumed_list = summary.get("resumed", [])

    def write_checkpoint(status="running"):
        from . import checkpoint
        run_state = dict(rows=writer.rows, frames=frames_w.n_frames, profiles=analysis.profiles,
                         t_wall=t_wall, t_total=t_total0 + time.perf_counter() - t_start,
                         resumed=resumed_list,
                         stopped_early=bool(summary.get("stopped_early")))
        meta = dict(status=status, step=sim.step_count, time_s=sim.t, n_steps=n_steps,
                    metric_every=metric_every, frame_every=frame_every, particles=sim.n,
                    versions=summary["versions"],
                    args=dict(scene=scene.NAME, scene_file=str(scene.PATH), params=params,
                              rotations=summary["rotations"], duration_s=duration_s, frames=frames,
                              movie=a["movie"], arch=a["arch"], precision=precision, seed=seed, dt=dt,
                              unsafe=unsafe, metrics_every_s=a["metrics_every_s"],
                              checkpoint_every_s=ck_every))
        checkpoint.save(out / checkpoint.FILE_NAME, sim, run_state, meta)
        summary["checkpoint"] = dict(file=checkpoint.FILE_NAME, step=sim.step_count, time_s=sim.t,
                                     wall_time_s=t_wall)
        writer.summary(summary)

    error = None
    compile_s = None
    counters0 = None
    stopped_whole = [False]   # stopped by a signal between launches: the state can be checkpointed
    bar = RunProgress(n_steps, sim.n, enabled=a["progress"])
    restoring = False   # while the checkpoint goes in: a failure then leaves the folder as it was
    ended_by_rule = False   # a resumed run whose stop rule already holds at its last sample
    try:
        if ck is None:
            sample_metrics()
            if n_frames > 0 or viewer is not None:
                sample_frame()
            compile_s = sim.warmup()
        else:
            compile_s = sim.warmup()    # compiles (a parallel warm-up steps once): before the restore
            from .checkpoint import restore
            restoring = True
            restore(sim, ck["fields"], ck["host"])
            restoring = False
            analysis.profiles = list(ck["run_state"]["profiles"])
            if dropped_end_sample and analysis.profiles:
                analysis.profiles = analysis.profiles[:-1]
            n_done = int(ck["run_state"]["frames"])
            frames_w.frames = [frames_w.frames_dir / f"frame_{k:05d}.png" for k in range(n_done)]
            for f in frames_w.frames_dir.glob("frame_*.png"):
                if f not in frames_w.frames:
                    f.unlink()
            if stop_when is not None:   # a stateful rule (sweep.HeldAbove) sees the rows before the resume
                fired = False
                for row in writer.rows:
                    fired = bool(stop_when(row))
                # it holds at the last sample (a checkpoint from before the rule was asked there):
                # the run ends where an uninterrupted one did; --extend takes it on past that
                ended_by_rule = fired and not a["extend"]
            log(f"resumed at step {sim.step_count} (t = {sim.t:.6g} s) from {out / 'checkpoint.npz'}")
            if a["extend"] and ck["run_state"].get("stopped_early"):
                log(f"warning: its stop rule had ended this run at t = {sim.t:.6g} s; --extend takes it on past that")
        sim.schedule.add(EverySteps(metric_every), timed(sample_metrics), name="metrics")
        from .io.exports import attach_run_exports   # streamed trajectory, --vtk-every (io/exports.py)
        attach_run_exports(sim, out, summary, wrap=timed)
        if viewer is not None or n_frames > 1:
            sim.schedule.add(EverySteps(frame_every if n_frames > 1 else metric_every),
                             timed(sample_frame), name="frames")
        done = sim.step_count
        counters0 = (done, int(sim.nl.builds[None]), sim.reorders, int(sim.nl.repairs[None]))   # this process's share of the run
        last_ck = time.monotonic()
        stop.deferred = True     # a stop signal now ends the run after the current launch
        deadline = a["deadline"]

        def over_time():
            return deadline is not None and time.monotonic() >= deadline

        if ended_by_rule:
            summary["stopped_early"] = True
        while done < n_steps and not ended_by_rule:
            # chunks end at multiples of metric_every (also after a resume from inside a chunk)
            nxt = min(n_steps, (done // metric_every + 1) * metric_every)
            t0, w0 = time.perf_counter(), writer_s[0]
            sim.advance(nxt - done, stop=lambda: stop.pending or over_time())
            t_wall += time.perf_counter() - t0 - (writer_s[0] - w0)
            done = sim.step_count
            bar.update(done)
            # a stop (signal, wall-time limit) at a sample comes before the stop rule is asked
            # there: the resume asks it again on that sample (ended_by_rule above)
            if done < n_steps and stop.pending:
                stopped_whole[0] = True
                stop.raise_pending()
            if done < n_steps and over_time():
                stopped_whole[0] = True
                stop.armed = False
                raise WallTimeLimit(a["max_wall_s"], out)
            if done == n_steps and done % metric_every != 0:
                sample_metrics()
            if stop_when is not None and writer.rows and stop_when(writer.rows[-1]):
                summary["stopped_early"] = True
                break
            if ck_every and done < n_steps and time.monotonic() - last_ck >= ck_every:
                try:
                    write_checkpoint()
                except Exception as exc:  # a full disk must not end the run: say so, go on
                    summary["checkpoint_error"] = repr(exc)
                    log(f"warning: checkpoint not written: {exc!r}")
                last_ck = time.monotonic()
    except BaseException as e:  # a SimulationError, a stop signal, a bug or a backend failure:
        error = e               # record it, keep the outputs, re-raise
    finally:
        stop.armed = False      # a second signal must not cut the clean-up short
        bar.close()
        if stopped_whole[0] and ck_every:   # a stop signal between launches: go on later from there
            try:
                write_checkpoint("interrupted")
                log(f"checkpoint written at step {sim.step_count} (t = {sim.t:.6g} s): "
                    f"continue with --resume {out}")
            except Exception as exc:
                summary["checkpoint_error"] = repr(exc)
        if restoring and error is not None:   # nothing was run: keep the run resumable as it is
            if viewer is not None:
                viewer.close()
            writer.close()
            for name, data in kept.items():
                tmp = out / f".{name}.kept.tmp"
                tmp.write_bytes(data)
                os.replace(tmp, out / name)
            if not isinstance(error, Exception):   # a stop signal: nothing to explain
                raise error
            raise SSFInputError(f"--resume: the checkpoint in {out} cannot be restored ({error}); the run "
                                "folder is left as it was; allowed: resuming with the code version "
                                "that wrote it, or starting the run afresh") from error
        movie_path = frames_w.close()
        if viewer is not None:
            viewer.close()
        summary.update(steps=sim.step_count, wall_time_s=t_wall, compile_time_s=compile_s,
                       total_time_s=t_total0 + time.perf_counter() - t_start,
                       particle_steps_per_s=(sim.step_count * sim.n / t_wall) if t_wall > 0 else None,
                       geometry_particle_steps_per_s=(sim.step_count * sim.ng / t_wall) if t_wall > 0 else None,
                       steps_per_s=(sim.step_count / t_wall) if t_wall > 0 else None,
                       simulated_time_s=sim.t, movie=str(movie_path.name) if movie_path else None,
                       frames_written=frames_w.n_frames)
        if counters0 is not None:
            try:
                summary["engine_counters"] = engine_counters(sim, counters0)
            except Exception as exc:  # a failed backend must not keep the failure out of summary.json
                summary["engine_counters_error"] = repr(exc)
        try:
            summary["results"].update(analysis.finish())
        except Exception as exc:  # analysis of a partial run must not hide the run's own error
            summary["results"]["analysis_error"] = repr(exc)
            if error is None:
                error = exc
        if error is None:
            summary["status"] = "completed"
            if ck_every:
                try:
                    write_checkpoint("completed")
                except Exception as exc:  # the results stand without a final checkpoint
                    summary["checkpoint_error"] = repr(exc)
        else:
            summary["status"] = "interrupted" if isinstance(error, KeyboardInterrupt) else "failed"
            summary["error"] = str(error) or type(error).__name__
        writer.summary(summary)
        writer.close()
    if error is not None:
        raise error
    log(f"done: {sim.step_count} steps in {t_wall:.1f} s "
        f"({summary['particle_steps_per_s'] or 0:.3g} particle-steps/s); results: "
        + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                    for k, v in summary["results"].items() if not isinstance(v, (dict, list))))
    return summary
