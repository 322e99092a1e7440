"""Shared machinery of the verification report: case registry, timing, convergence orders.

Contract
--------
* `register(name, title, order)` decorates a case function `fn(ctx: VerifyContext) -> dict`
  and adds it to `CASES` (name -> Case). A case returns a plain JSON-able dict (see
  `case_result`); the report writer renders it. Case families live one per file in this
  package and register themselves on import; a case whose optional physics module is missing
  raises `CaseSkipped` (rendered as 'skipped', not as a failure).
* `timed_advance(sim, n_steps, repeats)`: wall seconds of `n_steps` DEM steps with the JIT
  compile excluded (the step kernel is compiled by `sim.warmup()` first) and `ti.sync()` before
  the clock stops; the best of `repeats` runs, the state restored between runs, so the
  simulation ends in the state of one clean run of `n_steps` from its start.
* `observed_order(h, err)`: least-squares slope of log|err| against log h, and the pairwise
  orders between neighbouring points.
Timings are seconds of wall-clock time on the machine that ran the report (see report.json
'machine'); they compare knob settings with each other, not machines.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .. import runtime

CASES: dict = {}


class CaseSkipped(Exception):
    """Raised by a case that cannot run here (e.g. an optional physics module is missing)."""


@dataclass(frozen=True)
class Case:
    name: str
    title: str
    fn: Callable
    order: int = 100


def register(name: str, title: str, order: int = 100):
    """Decorator adding a case function to the registry under `name`."""
    def deco(fn):
        CASES[name] = Case(name, title, fn, order)
        return fn
    return deco


@dataclass
class VerifyContext:
    """What a case gets: sweep level ('smoke' < 'quick' < 'full'), backend, output folder,
    logger, and `extras`, a scratch dict through which cases share runs (the integrator case
    reads the collision and friction sweeps)."""
    level: str
    arch: str
    out_dir: Path
    log: Callable[[str], None] = print
    precision: str = "f64"
    extras: dict = field(default_factory=dict)

    LEVELS = ("smoke", "quick", "full")

    @property
    def quick(self) -> bool:
        return self.level != "full"

    @property
    def plot_dir(self) -> Path:
        p = self.out_dir / "plots"
        p.mkdir(parents=True, exist_ok=True)
        return p

    def init(self, precision: str | None = None) -> None:
        """(Re-)initialise Taichi for a case: every field of earlier cases becomes invalid."""
        runtime.init(self.arch, precision or self.precision)
        if (precision or self.precision) == "f32":
            import taichi as ti
            ti.set_logging_level(ti.ERROR)  # from_numpy of float64 host data warns per field

    @property
    def repeats(self) -> int:
        return {"smoke": 1, "quick": 3, "full": 5}[self.level]


def case_result(title: str, reference: str, knob: str, **kw) -> dict:
    """A case's result: title, reference (formula or citation), knob (what is swept), plus
    tables [{title, columns, rows}], plots [file names under plots/], headline {key: value},
    notes [str], data {free-form numbers for report.json}."""
    out = dict(title=title, reference=reference, knob=knob, tables=[], plots=[], headline={},
               notes=[], data={})
    out.update(kw)
    return out


# -- timing ------------------------------------------------------------------------------

def snapshot(sim) -> dict:
    """Host copy of the time-dependent state (positions, velocities, spins, step count)."""
    snap = dict(x=sim.x.to_numpy(), v=sim.v.to_numpy()[:sim.n], step=sim.step_count)
    if sim.rotation:
        snap["w"] = sim.w.to_numpy()[:sim.n]
    return snap


def restore(sim, snap: dict) -> None:
    sim.x.from_numpy(snap["x"])
    sim.positions_version += 1
    sim.nl.invalidate()          # positions set from outside: the next step rebuilds the list
    sim.set_velocities(snap["v"], snap.get("w"))
    sim.step_count = snap["step"]


def timed_advance(sim, n_steps: int, repeats: int = 1, check: bool = False) -> float:
    """Best-of-`repeats` wall seconds for `n_steps` steps, JIT excluded, ti.sync() included."""
    import taichi as ti
    start = snapshot(sim)
    sim.warmup()             # compiles the step kernel (a parallel one by taking a step)
    if check:
        sim.check()          # compiles the guard kernels outside the clock
    restore(sim, start)
    best = math.inf
    for k in range(max(1, repeats)):
        if k:
            restore(sim, start)
        ti.sync()
        t0 = time.perf_counter()
        sim.advance(n_steps, check=check)
        ti.sync()
        best = min(best, time.perf_counter() - t0)
    return best


# -- geometry on the host ------------------------------------------------------------------

def wall_normals_np(wall, x: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """Unit normals (N, dim) of `wall` at positions x (N, dim): the gradient of gap_np."""
    x = np.asarray(x, float)
    g = np.zeros_like(x)
    for k in range(x.shape[1]):
        e = np.zeros(x.shape[1])
        e[k] = h
        g[:, k] = (wall.gap_np(x + e) - wall.gap_np(x - e)) / (2 * h)
    return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)


def contact_list(model, x: np.ndarray):
    """Touching pairs and grain-wall contacts at positions x (N, dim) m: (pairs (P, 2) int,
    pair overlaps (P,) m, wall contacts [(i, wall index, overlap m, normal)])."""
    from scipy.spatial import cKDTree
    r = model.radius
    pairs = np.zeros((0, 2), int)
    ov = np.zeros(0)
    if len(x) > 1:
        pairs = cKDTree(x).query_pairs(2 * r.max(), output_type="ndarray")
        if len(pairs):
            dist = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
            ov = r[pairs[:, 0]] + r[pairs[:, 1]] - dist
            keep = ov > 0
            pairs, ov = pairs[keep], ov[keep]
    walls = []
    for k, wall in enumerate(model.walls):
        if not len(x):
            break
        gap = wall.gap_np(x)
        idx = np.flatnonzero(gap < r)
        if len(idx):
            nrm = wall_normals_np(wall, x[idx])
            walls += [(int(i), k, float(r[i] - gap[i]), nrm[q]) for q, i in enumerate(idx)]
    return pairs, ov, walls


# -- convergence ---------------------------------------------------------------------------

def observed_order(h, err, floor: float = 1e-13) -> dict:
    """Slope of log|err| vs log h (least squares over the points with |err| > floor), and the
    pairwise orders log(e_k/e_k+1)/log(h_k/h_k+1) for h sorted from coarse to fine."""
    h = np.asarray(h, float)
    e = np.abs(np.asarray(err, float))
    idx = np.argsort(-h)
    h, e = h[idx], e[idx]
    ok = e > floor
    slope = None
    if ok.sum() >= 2:
        slope = float(np.polyfit(np.log(h[ok]), np.log(e[ok]), 1)[0])
    pair = []
    for a in range(len(h) - 1):
        if e[a] > floor and e[a + 1] > floor:
            pair.append(float(math.log(e[a] / e[a + 1]) / math.log(h[a] / h[a + 1])))
        else:
            pair.append(None)
    return dict(lsq=slope, pairwise=pair)


def fine_order(h, err, n_fine: int = 4, floor: float = 1e-13):
    """Least-squares order over the `n_fine` finest points (the asymptotic range)."""
    h = np.asarray(h, float)
    e = np.asarray(err, float)
    idx = np.argsort(h)[:n_fine]
    return observed_order(h[idx], e[idx], floor)["lsq"]


def cost_to_halve(order: float | None) -> float | None:
    """Factor on run time to halve the error at a given order (cost ~ 1/h): 2**(1/order)."""
    if order is None or not order > 0:
        return None
    return float(2.0 ** (1.0 / order))


def fmt(v, digits: int = 3) -> str:
    """Compact number formatting for report tables."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        if 1e-3 <= abs(v) < 1e4:
            return f"{v:.{digits}g}"
        return f"{v:.{digits - 1}e}"
    return str(v)
