"""Fill-and-settle: let a loosely packed bed fall and come to rest, with an on-disk cache.

Contract: `settle(model, ...)` runs a Simulation of `model` (walls at rest) until the kinetic
energy per grain falls below `ke_per_grain_J` (checked every `check_s`) or `max_time_s` passes,
and returns the settled positions (N, dim) m. `premix(model, duration_s, ...)` runs `model` as
it is (turning drum, baffles) for `duration_s` and returns the final positions, velocities and
spins, e.g. the bed a mixing run leaves before bonds form (thesis ch. 6). Results are cached
under `cache_dir` keyed by a hash of everything that determines them, so repeated runs and
tests reuse a settled or premixed bed.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from . import runtime


def default_cache_dir() -> Path:
    return Path(os.environ.get("SSF_CACHE", Path.home() / ".cache" / "ssf_taichi" / "beds"))


def _key(model, max_time_s, ke_per_grain_J, dt, kind: str = "settle") -> str:
    h = hashlib.sha256()
    for a in (model.x, model.radius, model.mass, model.geom_ref, model.geom_radius):
        h.update(np.ascontiguousarray(a).tobytes())
    if kind != "settle":
        for a in (model.v, model.w, model.geom_motion):
            h.update(np.ascontiguousarray(a).tobytes())
    meta = dict(walls=[w.describe() for w in model.walls], material=model.material.as_dict(),
                gravity=model.gravity, t=max_time_s, ke=ke_per_grain_J, dt=dt,
                precision=runtime.current()["precision"], v=4)
    if kind != "settle":
        meta.update(kind=kind, motions=[repr(m) for m in model.motions])
    h.update(json.dumps(meta, sort_keys=True, default=str).encode())
    return h.hexdigest()[:20]


def _cached(path: Path, compute) -> dict:
    """The arrays stored at `path` (npz), or `compute()`'s dict of arrays, stored there
    atomically (a truncated or unwritable cache file is simply recomputed / skipped)."""
    if path.exists():
        try:
            with np.load(path) as z:
                return {k: z[k] for k in z.files}
        except Exception:
            pass
    out = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **out)
        os.replace(tmp, path)
    except OSError:
        pass
    return out


def settle(model, max_time_s: float = 1.0, ke_per_grain_J: float = 1e-9, check_s: float = 0.05,
           dt: float | None = None, cache_dir: Path | None = None, log=print,
           unsafe: bool = False) -> np.ndarray:
    from .engine import Simulation
    cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()

    def compute():
        sim = Simulation(model, dt=dt, unsafe=unsafe)
        steps = max(1, int(round(check_s / sim.dt)))
        t_run = 0.0
        ke = np.inf
        while t_run < max_time_s:
            sim.advance(steps)
            t_run += steps * sim.dt
            ke = sim.check()["kinetic_energy_J"] / max(model.n_grains, 1)
            if ke < ke_per_grain_J:
                break
        log(f"settled {model.n_grains} grains in {t_run:.2f} s simulated (KE/grain {ke:.2e} J)")
        return dict(x=sim.state()["x"])
    return _cached(cache_dir / f"bed_{_key(model, max_time_s, ke_per_grain_J, dt)}.npz", compute)["x"]


def premix(model, duration_s: float, dt: float | None = None, cache_dir: Path | None = None,
           log=print, unsafe: bool = False) -> dict:
    """Run `model` for `duration_s` s (walls and geometry moving as the model says) and return
    dict(x, v[, w]) of the grains at the end (m, m/s, rad/s); cached like `settle`."""
    from .engine import Simulation
    cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()

    def compute():
        sim = Simulation(model, dt=dt, unsafe=unsafe)
        sim.run(duration_s)
        st = sim.state()
        log(f"premixed {model.n_grains} grains for {sim.t:.3g} s simulated")
        return {k: st[k] for k in ("x", "v", "w") if k in st}
    return _cached(cache_dir / f"premix_{_key(model, duration_s, 0.0, dt, kind='premix')}.npz", compute)


def layer_tags(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Two colours in layers along `axis`: the half of the grains with larger coordinate is 1."""
    if len(x) == 0:
        return np.zeros(0, np.int32)
    order = np.argsort(x[:, axis], kind="stable")
    tag = np.zeros(len(x), np.int32)
    tag[order[len(x) // 2:]] = 1
    return tag
