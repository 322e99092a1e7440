"""Run driver: scene -> model -> simulation -> analysis and outputs (data flows one way).

Contract: `run_scene(name, overrides, ...)` validates every input before touching the output
folder's contents or compiling anything, then runs the scene for the requested rotations or
duration, writing the output contract (see io/output.py) as it goes. On a SimulationError the
outputs written so far are flushed, summary.json records status 'failed' and the error, and the
error is re-raised. Returns the summary dict.
"""
from __future__ import annotations

import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__, runtime
from .errors import SSFInputError, SimulationError
from .io.output import RunWriter, default_out_dir
from .scene import Context, load_scene, resolve_params
from .progress import RunProgress
from .schedule import EverySteps


def _versions() -> dict:
    import taichi as ti
    out = dict(ssf_taichi=__version__, python=platform.python_version(), numpy=np.__version__,
               taichi=".".join(map(str, ti.__version__)))
    return out


def run_scene(scene_name: str, overrides: dict | None = None, rotations: float | None = None,
              duration_s: float | None = None, out_dir: str | Path | None = None,
              frames: int | None = None, movie: str = "mp4", live: bool = False,
              arch: str = "cpu", precision: str = runtime.DEFAULT_PRECISION, seed: int = 0,
              dt: float | None = None, unsafe: bool = False, progress: bool = True,
              metrics_every_s: float | None = None, stop_when=None, log=print) -> dict:
    """Run a scene; see the module docstring. `stop_when(row) -> bool` (optional) ends the run
    early after a metrics sample (e.g. once the entropy passes a threshold)."""
    scene = load_scene(scene_name)
    params = resolve_params(scene, overrides or {})
    if rotations is not None and duration_s is not None:
        raise SSFInputError("give either --rotations or --duration, not both")
    if rotations is not None and not rotations >= 0:
        raise SSFInputError(f"rotations must be >= 0; got {rotations}")
    if duration_s is not None and not duration_s >= 0:
        raise SSFInputError(f"duration must be >= 0 s; got {duration_s}")
    if movie not in ("mp4", "gif", "none"):
        raise SSFInputError(f"movie must be mp4, gif or none; got {movie!r}")
    if frames is not None and frames < 0:
        raise SSFInputError(f"frames must be >= 0; got {frames}")
    concrete = runtime.resolve_arch(arch)
    if precision not in runtime.PRECISIONS:
        raise SSFInputError(f"precision must be f32 or f64; got {precision!r}")

    t_start = time.perf_counter()
    runtime.init(concrete, precision, seed=seed)
    ctx = Context(seed=seed, arch=concrete, precision=precision, dt=dt, unsafe=unsafe, log=log)
    t_setup = time.perf_counter()
    setup = scene.build(params, ctx)
    from .engine import Simulation
    sim = (setup.simulation or Simulation)(setup.model, dt=dt, unsafe=unsafe, **setup.sim_kwargs)
    setup_s = time.perf_counter() - t_setup

    default = getattr(scene, "DEFAULT_RUN", {"duration_s": 1.0})
    if callable(default):  # a scene whose default length depends on its parameters
        default = default(params)
    if rotations is None and duration_s is None:
        rotations = default.get("rotations")
        duration_s = default.get("duration_s")
    if rotations is not None:
        if not setup.omega:
            raise SSFInputError(f"scene {scene.NAME!r} does not rotate: use --duration SECONDS")
        duration_s = rotations * 2 * math.pi / abs(setup.omega)
    n_steps = int(round(duration_s / sim.dt))
    n_frames = frames if frames is not None else 60
    metrics_every_s = metrics_every_s or (duration_s / 100 if duration_s > 0 else 1.0)
    metric_every = max(1, int(round(metrics_every_s / sim.dt)))
    frame_every = max(1, n_steps // max(n_frames - 1, 1)) if n_frames > 1 else n_steps + 1

    out = Path(out_dir) if out_dir else default_out_dir(scene.NAME)
    writer = RunWriter(out)
    from .io.movie import FrameWriter
    frames_w = FrameWriter(out, movie=movie if n_frames > 0 else "none")
    from .analysis_run import RunAnalysis
    analysis = RunAnalysis(setup, sim, writer)
    viewer = None
    live_state = None
    if live:
        from .io.live import LiveView
        viewer = LiveView.try_open(f"ssf_taichi: {scene.NAME}", (setup.view.width_px, setup.view.width_px))
    live_state = None if not live else ("opened" if viewer is not None else "unavailable (headless)")

    summary = dict(scene=scene.NAME, scene_file=str(scene.PATH), status="running",
                   parameters={k: dict(value=v, unit=next(p.unit for p in scene.PARAMS if p.name == k))
                               for k, v in params.items()},
                   parameters_si=setup.parameters_si, arch=concrete, precision=precision, seed=seed,
                   particles=sim.n, geometry_particles=sim.ng,
                   modules=[m.name for m in setup.model.modules],
                   dt_s=sim.dt, dt_source="user" if dt else "default", unsafe=unsafe,
                   dt_limits_s=sim.limits, material=setup.model.material.as_dict(),
                   duration_s=duration_s, rotations=(duration_s * abs(setup.omega) / (2 * math.pi)
                                                     if setup.omega else None),
                   steps=0, wall_time_s=None, particle_steps_per_s=None, setup_time_s=setup_s,
                   kernel=sim.kernel, integrator=sim.integrator.name, live_window=live_state, versions=_versions(),
                   timing_note="wall_time_s counts DEM stepping only: JIT compilation (warm-up), "
                               "settling, sampling, rendering and writing are excluded; "
                               "particle_steps_per_s counts grains (geometry particles separately)",
                   command=" ".join(sys.argv),
                   results=dict(setup.results))
    writer.summary(summary)
    log(f"{scene.NAME}: {sim.n} grains, {sim.ng} geometry particles, dt = {sim.dt:.3g} s "
        f"({summary['dt_source']}; limit {sim.limits['dt_limit']:.3g} s), {n_steps} steps "
        f"({duration_s:.3g} s) -> {out}")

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

    t_wall = 0.0
    error = None
    compile_s = None
    bar = RunProgress(n_steps, sim.n, enabled=progress)
    try:
        sample_metrics()
        if n_frames > 0 or viewer is not None:
            sample_frame()
        compile_s = sim.warmup()
        sim.schedule.add(EverySteps(metric_every), timed(sample_metrics), name="metrics")
        if viewer is not None or n_frames > 1:
            sim.schedule.add(EverySteps(frame_every if n_frames > 1 else metric_every),
                             timed(sample_frame), name="frames")
        done = sim.step_count
        while done < n_steps:
            nxt = min(n_steps, done + metric_every)
            t0, w0 = time.perf_counter(), writer_s[0]
            sim.advance(nxt - done)
            t_wall += time.perf_counter() - t0 - (writer_s[0] - w0)
            done = nxt
            bar.update(done)
            if done == n_steps and done % metric_every != 0:
                sample_metrics()
            if stop_when is not None and writer.rows and stop_when(writer.rows[-1]):
                summary["stopped_early"] = True
                break
    except SimulationError as e:
        error = e
    except KeyboardInterrupt as e:
        error = e
    except BaseException as e:  # a bug or a backend failure: record it, keep the outputs, re-raise
        error = e
    finally:
        bar.close()
        movie_path = frames_w.close()
        if viewer is not None:
            viewer.close()
        summary.update(steps=sim.step_count, wall_time_s=t_wall, compile_time_s=compile_s,
                       total_time_s=time.perf_counter() - t_start,
                       particle_steps_per_s=(sim.step_count * sim.n / t_wall) if t_wall > 0 else None,
                       geometry_particle_steps_per_s=(sim.step_count * sim.ng / t_wall) if t_wall > 0 else None,
                       steps_per_s=(sim.step_count / t_wall) if t_wall > 0 else None,
                       simulated_time_s=sim.t, movie=str(movie_path.name) if movie_path else None,
                       frames_written=frames_w.n_frames)
        try:
            summary["results"].update(analysis.finish())
        except Exception as exc:  # analysis of a partial run must not hide the run's own error
            summary["results"]["analysis_error"] = repr(exc)
            if error is None:
                raise
        if error is None:
            summary["status"] = "completed"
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
