"""Default run length and estimated run time of a scene (what `python -m ssf_taichi list` shows).

Contract:
  `default_run(scene, params=None) -> dict(duration_s, rotations, rpm)`: the scene's DEFAULT_RUN
      evaluated on its default parameters (or `params`); rotations are converted to seconds with
      the drum (or blade) speed the parameters give (`rpm`, or the helix mixer's `case`).
  `estimate_s(scene, params=None, outputs="outputs") -> (seconds or None, basis)`: the expected
      wall time of that run on this machine, JIT compilation and settling included:
      1. from completed runs of the same scene with its default parameters found under
         `outputs` (summary.json: wall seconds per simulated second plus fixed overhead; any run
         length, any seed), measured here;
      2. else from the reference table below (measured on the 2-core development machine)
         scaled by `machine_factor()` (a 10 ms numpy benchmark against its time there).
      None for a scene without reference (a user's own scene file) and no earlier run.
  `describe_run(name) -> str`: one line for `list`.
Estimates are order-of-magnitude guides (a machine shared with other jobs runs slower).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

#: scene -> (grains of the default run, wall seconds per simulated second, fixed overhead s:
#: compile, settling of a cached bed, analysis); 2-core development machine, quiet, float64
REFERENCE = {
    "box": (2000, 3.9, 15.0),
    "drum2d": (1137, 2.1, 3.0),
    "heat_drum2d": (1137, 2.2, 3.0),
    "spray2d": (1137, 3.0, 3.5),
    "bonds2d": (1137, 2.0, 4.0),
    "probe": (192, 0.035, 7.0),
    "drum3d": (36000, 120.0, 90.0),
    "helix_mixer": (13248, 55.0, 12.0),
    "ssf_drum": (1137, 0.0003, 20.0),
}
#: the benchmark's time on that machine, s (minimum of 15 repeats)
REFERENCE_BENCH_S = 0.0094


def _bench() -> float:
    import numpy as np
    a = np.random.default_rng(0).random(200_000)
    t0 = time.perf_counter()
    for _ in range(5):
        np.sort(a)
        np.cumsum(a)
        float((a * a + a).sum())
    return time.perf_counter() - t0


_factor: dict = {}


def machine_factor(repeats: int = 5) -> float:
    """This machine's time for the benchmark over the reference machine's (> 1: slower)."""
    if "f" not in _factor:
        _factor["f"] = min(_bench() for _ in range(repeats)) / REFERENCE_BENCH_S
    return _factor["f"]


def _rpm(scene, p) -> float | None:
    if scene.NAME == "helix_mixer" and p.get("case"):
        cases = getattr(scene, "CASES", {})
        if p["case"] in cases:
            return float(cases[p["case"]][1])
    v = p.get("rpm")
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def default_run(scene, params: dict | None = None) -> dict:
    from .scene import resolve_params
    p = resolve_params(scene, params or {})
    d = getattr(scene, "DEFAULT_RUN", {"duration_s": 1.0})
    if callable(d):
        d = d(p)
    rpm = _rpm(scene, p)
    rot = d.get("rotations")
    dur = d.get("duration_s")
    if rot is not None and dur is None and rpm:
        dur = rot * 60.0 / abs(rpm)
    return dict(duration_s=dur, rotations=rot, rpm=rpm)


def _history(name: str, defaults: dict, outputs) -> tuple | None:
    root = Path(outputs)
    if not root.is_dir():
        return None
    rates, overheads = [], []
    for k, f in enumerate(root.glob("**/summary.json")):
        if k >= 500:
            break
        try:
            s = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if (s.get("scene") != name or s.get("status") != "completed" or not s.get("simulated_time_s")
                or not s.get("wall_time_s")):
            continue
        given = {k: v.get("value") if isinstance(v, dict) else v for k, v in (s.get("parameters") or {}).items()}
        if given != defaults:
            continue
        rates.append(s["wall_time_s"] / s["simulated_time_s"])
        overheads.append(max((s.get("total_time_s") or s["wall_time_s"]) - s["wall_time_s"], 0.0))
    if not rates:
        return None
    rates.sort()
    overheads.sort()
    return rates[len(rates) // 2], overheads[len(overheads) // 2], len(rates)


def estimate_s(scene, params: dict | None = None, outputs="outputs") -> tuple:
    run = default_run(scene, params)
    dur = run["duration_s"]
    if dur is None:
        return None, "no run length"
    from .scene import resolve_params
    ref = REFERENCE.get(scene.NAME)
    hist = _history(scene.NAME, resolve_params(scene, {}), outputs) if not params else None
    if hist is not None:
        rate, over, n = hist
        return over + rate * dur, f"from {n} earlier run{'s' if n > 1 else ''} in {outputs}/"
    if ref is None:
        return None, "no reference for this scene"
    f = machine_factor()
    return f * (ref[2] + ref[1] * dur), f"reference rate x machine factor {f:.2g}"


def _fmt_time(s: float) -> str:
    if s < 90:
        return f"{s:.2g} s" if s < 10 else f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    if s < 2 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} days"


def describe_run(name: str, outputs="outputs") -> str:
    from .scene import load_scene
    scene = load_scene(name)
    run = default_run(scene)
    dur = run["duration_s"]
    if run["rotations"] is not None:
        length = f"{run['rotations']:g} rotations" + (f" at {run['rpm']:g} rpm ({_fmt_time(dur)} simulated)"
                                                       if dur is not None else "")
    else:
        length = f"{_fmt_time(dur)} simulated" if dur is not None else "unknown"
    est, basis = estimate_s(scene, outputs=outputs)
    tail = (f"estimated run time here ~{_fmt_time(est)} ({basis})" if est is not None and math.isfinite(est)
            else f"estimated run time: unknown ({basis})")
    return f"default run: {length}; {tail}"
