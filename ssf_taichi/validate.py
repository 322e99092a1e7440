"""Input checks shared by the command line, the scene parameters and the Python API.

Contract: each checker takes the input's name (as the user wrote it: `--dt`, `fill`,
`duration_s`), the value and the allowed set, and returns the value in its canonical type
(float, int, bool, str) or raises SSFInputError with one line:
    "<name> = <value> is not allowed; allowed: <what is allowed>".
Numbers must be finite (NaN and inf are refused everywhere) and of the right kind: a bool is
not a number, an integer input refuses 2.5 (2.0 is taken as 2). Nothing here imports Taichi,
allocates or touches files other than reading their metadata.
"""
from __future__ import annotations

import math
import numbers
from pathlib import Path

from .errors import SSFInputError


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return repr(v) if isinstance(v, str) else str(v)


def refuse(name: str, value, allowed: str, why: str = "is not allowed"):
    """Raise the one-line refusal for input `name`."""
    raise SSFInputError(f"{name} = {_fmt(value)} {why}; allowed: {allowed}")


def range_text(lo=None, hi=None, lo_open=False, hi_open=False, unit: str = "", kind="a number") -> str:
    if lo is None and hi is None:
        return f"{kind} (finite)"
    a = "(" if lo_open or lo is None else "["
    b = ")" if hi_open or hi is None else "]"
    lo_s = "-inf" if lo is None else _fmt(lo)
    hi_s = "inf" if hi is None else _fmt(hi)
    return f"{kind} in {a}{lo_s}, {hi_s}{b}" + (f" {unit}" if unit and unit != "-" else "")


def _in_range(v, lo, hi, lo_open, hi_open) -> bool:
    if lo is not None and (v < lo or (lo_open and v == lo)):
        return False
    if hi is not None and (v > hi or (hi_open and v == hi)):
        return False
    return True


def real(name: str, value, lo=None, hi=None, lo_open=False, hi_open=False, unit: str = "",
         allow_none: bool = False) -> float | None:
    """A finite real number in the given range (a str is refused: parse text first)."""
    if value is None and allow_none:
        return None
    allowed = range_text(lo, hi, lo_open, hi_open, unit)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        refuse(name, value, allowed, "is not a number")
    v = float(value)
    if not math.isfinite(v):
        refuse(name, value, allowed, "is not a finite number")
    if not _in_range(v, lo, hi, lo_open, hi_open):
        refuse(name, value, allowed, "is out of range")
    return v


def integer(name: str, value, lo=None, hi=None, allow_none: bool = False) -> int | None:
    """An integer in [lo, hi]; an integral float (2.0) is accepted, 2.5, NaN, bools are not."""
    if value is None and allow_none:
        return None
    allowed = range_text(lo, hi, unit="", kind="an integer")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        refuse(name, value, allowed, "is not an integer")
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = float(value)
        if not math.isfinite(f) or f != int(f):
            refuse(name, value, allowed, "is not an integer")
        v = int(f)
    if not _in_range(v, lo, hi, False, False):
        refuse(name, value, allowed, "is out of range")
    return v


def flag(name: str, value) -> bool:
    """A bool (numpy bools included)."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    refuse(name, value, "true or false")


def choice(name: str, value, choices) -> object:
    if value not in tuple(choices):
        refuse(name, value, "one of " + ", ".join(str(c) for c in choices))
    return value


def text(name: str, value, allow_none: bool = False) -> str | None:
    if value is None and allow_none:
        return None
    if isinstance(value, Path):
        return str(value)
    if not isinstance(value, str):
        refuse(name, value, "a string")
    return value


def input_file(name: str, value, suffixes=None) -> Path:
    """An existing, readable regular file (with one of `suffixes`, lower case, if given)."""
    import os
    p = Path(text(name, value))
    what = "an existing readable file" + (f" ({', '.join(suffixes)})" if suffixes else "")
    if not p.exists():
        refuse(name, str(p), what, "does not exist")
    if not p.is_file():
        refuse(name, str(p), what, "is not a regular file")
    if not os.access(p, os.R_OK):
        refuse(name, str(p), what, "is not readable")
    if suffixes and p.suffix.lower() not in suffixes:
        refuse(name, str(p), what, "has an unsupported type")
    return p


def read_trajectory_file(path, what: str = "trajectory") -> dict:
    """The arrays of a stored trajectory (.npz written by Trajectory.save), checked: times_s
    (F,) strictly increasing, x (F, N, dim) finite with dim 2 or 3, radius (N,) > 0, optional
    geom_x (F, G, dim), v (F, N, dim), tag (N,), meta_json (JSON text). Returns a dict of them
    (meta as a dict or None); SSFInputError naming `what` and the file otherwise."""
    import json
    import numpy as np
    path = Path(path)
    from .io.trajectory_h5 import is_hdf5, read_checked
    if is_hdf5(path):   # a streamed run's trajectory.h5: the same checks, datasets read lazily
        return read_checked(path, what)
    allowed = "a trajectory.npz written by a run with store_trajectory (times_s, x, radius)"
    if not path.is_file():
        refuse(what, str(path), allowed, "does not exist" if not path.exists() else "is not a file")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # zip, format or pickle errors of a truncated or foreign file
        refuse(what, str(path), allowed, f"is not a readable .npz archive ({type(e).__name__})")
    missing = [k for k in ("times_s", "x", "radius") if k not in d]
    if missing:
        refuse(what, str(path), allowed, f"lacks array(s) {', '.join(missing)}")
    t, x, r = d["times_s"], d["x"], d["radius"]

    def bad(problem):
        refuse(what, str(path), allowed, problem)
    for k, a in d.items():
        if k != "meta_json" and a.dtype.kind not in "biuf":
            bad(f"array {k} is not numeric ({a.dtype})")
    if t.ndim != 1 or len(t) == 0:
        bad(f"times_s has shape {t.shape}, not (frames,) with frames >= 1")
    if x.ndim != 3 or x.shape[0] != len(t) or x.shape[2] not in (2, 3):
        bad(f"x has shape {x.shape}, not (frames={len(t)}, grains, 2 or 3)")
    if r.shape != (x.shape[1],):
        bad(f"radius has shape {r.shape}, not ({x.shape[1]},)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(r))):
        bad("times_s, x or radius holds NaN or inf")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        bad("times_s does not increase strictly")
    if not np.all(r > 0):
        bad("a radius is <= 0 m")
    g = d.get("geom_x")
    if g is not None and (g.ndim != 3 or g.shape[0] != len(t) or g.shape[2] != x.shape[2]
                          or not np.all(np.isfinite(g))):
        bad(f"geom_x has shape {g.shape} or non-finite values")
    v = d.get("v")
    if v is not None and (v.shape != x.shape or not np.all(np.isfinite(v))):
        bad(f"v has shape {v.shape} (x: {x.shape}) or non-finite values")
    tag = d.get("tag")
    if tag is not None and tag.shape != (x.shape[1],):
        bad(f"tag has shape {tag.shape}, not ({x.shape[1]},)")
    meta = None
    if "meta_json" in d:
        try:
            meta = json.loads(str(d["meta_json"]))
        except ValueError:
            bad("meta_json is not valid JSON")
    return dict(times_s=t, x=x, radius=r, geom_x=g, v=v, tag=tag, meta=meta)


def check_trajectory_file(path, what: str = "trajectory") -> None:
    read_trajectory_file(path, what)
