"""Work-precision verification report (`python -m ssf_taichi verify [--quick] [--out DIR]`).

Contract: `run_verify(quick=False, out_dir=None, arch="cpu", cases=None, log=print)` runs the
registered cases (all, or the names in `cases`, in registry order), each on a fresh Taichi
runtime, and writes into `out_dir` (default outputs/verify-<timestamp>):
  report.md    reference, measured error and wall time per knob setting, plots, notes,
  report.json  the same numbers in full (report['cases'][name]['data'] holds the raw sweeps),
  plots/*.png  error against wall time (log-log) and against the knob.
`smoke=True` runs the smallest sweeps (a few knob values; for the test suite). Returns the
report dict. A case that raises is recorded with status 'failed' and its error
(the other cases still run); a case that cannot run here (optional physics module absent)
is 'skipped'. Timings exclude JIT compilation (warm-up, then ti.sync() before the clock stops).

Case families, one file each, registering themselves in `common.CASES`:
  guards.py      default dt, accepted limit and refusal message (tabulation, no run),
  collisions.py  pair and wall collisions (restitution, contact time, peak overlap; clamped),
  integrator.py  lagged vs predicted damping velocity (accuracy, cost, stability),
  friction.py    tangential viscous friction stability of a touching spinning cluster,
  stiffness.py   settled bed and drum mixing at k_n x1, x4, x16 (full: x64),
  precision.py   the DEM state in float32 against float64 (free flight, collisions, drum),
  bonds.py       breaking time of a bond pulled at constant speed against dt,
  darcy.py       gas pressure solver: Jacobi vs AMG-CG, true error vs wall time and work, M = 16-256,
  modules.py     heat exchange against the heat step and precision; water balance over a long
                 run (each skipped if its module, ssf_taichi.modules.heat / .water, is absent).
A new case is a function `fn(ctx) -> common.case_result(...)` decorated with
`@common.register(name, title, order)` in a module imported below.
"""
from __future__ import annotations

import os
import platform
import sys
import time
import traceback
from datetime import datetime
from pathlib import Path

from .common import CASES, CaseSkipped, VerifyContext
from . import bonds, collisions, darcy, friction, guards, integrator, modules, precision, stiffness, twophase  # noqa: F401  (register cases)
from .report import write_report

__all__ = ["run_verify", "CASES", "default_out_dir"]


def default_out_dir(root: str | Path = "outputs") -> Path:
    from ..io.output import default_out_dir as run_dir
    return run_dir("verify", root)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{platform.system()} {cpu}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}"


def _headline(cases: dict) -> list[dict]:
    """Collect the cases' headline items (each case may return a list under data['headline_text'])."""
    items = []
    for c in cases.values():
        items += c.get("headline_text", [])
    return items


def run_verify(quick: bool = False, out_dir=None, arch: str = "cpu", cases=None, log=print,
               smoke: bool = False) -> dict:
    from .. import runtime
    from ..errors import SSFInputError
    import taichi as ti
    names = sorted(CASES, key=lambda n: CASES[n].order)
    if cases is not None:
        unknown = [c for c in cases if c not in CASES]
        if unknown:
            raise SSFInputError(f"unknown verify case(s) {', '.join(unknown)}; allowed: {', '.join(names)}")
        names = [n for n in names if n in cases]
    concrete = runtime.resolve_arch(arch)
    out = Path(out_dir) if out_dir else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    level = "smoke" if smoke else ("quick" if quick else "full")
    ctx = VerifyContext(level=level, arch=concrete, out_dir=out, log=log)
    t_all = time.perf_counter()
    results = {}
    log(f"verify ({level}): {len(names)} cases -> {out}")
    for name in names:
        c = CASES[name]
        log(f"[{name}] {c.title}")
        t0 = time.perf_counter()
        try:
            res = c.fn(ctx)
            res["status"] = "ok"
        except CaseSkipped as e:
            res = dict(title=c.title, status="skipped", error=str(e))
        except Exception as e:  # a broken case must not hide the others: record and go on
            res = dict(title=c.title, status="failed", error=f"{type(e).__name__}: {e}",
                       traceback=traceback.format_exc())
            log(f"[{name}] FAILED: {type(e).__name__}: {e}")
        res["time_s"] = time.perf_counter() - t0
        results[name] = res
        log(f"[{name}] {res['status']} in {res['time_s']:.1f} s")
    report = dict(
        meta=dict(quick=level != "full", level=level, arch=concrete, date=datetime.now().isoformat(timespec="seconds"),
                  command=" ".join(["python -m ssf_taichi verify"] + (["--quick"] if quick else [])
                                   + ([f"--out {out_dir}"] if out_dir else [])),
                  argv=" ".join(sys.argv), machine=_machine(), repeats=ctx.repeats,
                  taichi=".".join(map(str, ti.__version__)), total_time_s=time.perf_counter() - t_all,
                  timing_note="wall times exclude JIT compilation (warm-up first) and end with "
                              "ti.sync(); best of `repeats` runs where repeated"),
        headline=_headline(results), cases=results)
    paths = write_report(out, report)
    report["paths"] = paths
    failed = [n for n, r in results.items() if r["status"] == "failed"]
    log(f"verify: report in {paths['md']} ({report['meta']['total_time_s']:.1f} s)"
        + (f"; FAILED cases: {', '.join(failed)}" if failed else ""))
    return report
