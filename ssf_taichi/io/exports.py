"""Run-folder outputs that are written as the run goes, beyond metrics and frames.

Contract: `attach_run_exports(sim, out_dir, summary, wrap=None)` is called once by the run
driver after the simulation is built and its writers are scheduled, before the first step:
  * every module with a `bind_output(out_dir)` method is told the run folder (the trajectory
    recorder then streams its frames into out_dir/trajectory.h5 instead of memory);
  * when VTK snapshots were requested (`io.vtk.request(N)`, the CLI's `scene --vtk-every N`), a
    `io.vtk.VTKWriter` writes one now (t = 0) and then every N steps through the simulation's
    schedule; `summary["vtk"]` describes them (dict updated in place).
`wrap(fn) -> action(sim)` lets the driver time the writer (its time is not DEM time); by
default the action just calls fn().
"""
from __future__ import annotations


def attach_run_exports(sim, out_dir, summary: dict, wrap=None):
    from ..schedule import EverySteps
    from . import vtk
    for m in sim.model.modules:
        bind = getattr(m, "bind_output", None)
        if callable(bind):
            bind(out_dir)
    every = vtk.requested()
    if not every:
        return None
    w = vtk.VTKWriter(out_dir, sim, every_steps=every)
    w.write()
    act = wrap(w.write) if wrap is not None else (lambda _sim: w.write())
    sim.schedule.add(EverySteps(every), act, name="vtk")
    summary["vtk"] = w.info
    return w
