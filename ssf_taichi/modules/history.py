"""Prescribed wall-temperature histories T_wall(t) for the heat module (docs/model.md section 5.4).

Contract: a history is a frozen dataclass, kelvin inside the code (scene files convert degC):
  `history(t_s) -> float`  wall temperature (K) at time t (s),
  `bounds_K() -> (lo, hi)` its extremes over all time (for the a-priori stability check),
  `describe() -> dict`     JSON-able, in K and s.
Kinds:
  ConstantT(T_K)                           the same temperature at all times,
  StepT(before_K, after_K, t_step_s)       before_K for t < t_step_s, after_K from t_step_s on,
  TableT(times_s, temps_K)                 piecewise linear in time, held at the end values
                                           outside the table (the thesis' measured wall curves).
`table_from_csv(path)` reads a two-column CSV with a header `time_s,T_C` or `time_s,T_K` and
returns a TableT; `from_scene(T0_C, T1_C, t_step_s, csv)` is the scene-edge helper (degC in).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SSFInputError

ZERO_C_K = 273.15


@dataclass(frozen=True)
class ConstantT:
    """Constant wall temperature T_K (K)."""
    T_K: float

    def __post_init__(self):
        if not self.T_K > 0:
            raise SSFInputError(f"wall temperature T_K must be > 0 K; got {self.T_K}")

    def __call__(self, t: float) -> float:
        return float(self.T_K)

    def bounds_K(self) -> tuple:
        return (self.T_K, self.T_K)

    def describe(self) -> dict:
        return {"kind": "constant", "T_K": self.T_K}


@dataclass(frozen=True)
class StepT:
    """Step from before_K to after_K (K) at t_step_s (s)."""
    before_K: float
    after_K: float
    t_step_s: float = 0.0

    def __post_init__(self):
        if not (self.before_K > 0 and self.after_K > 0):
            raise SSFInputError(f"wall temperatures must be > 0 K; got {self.before_K}, {self.after_K}")

    def __call__(self, t: float) -> float:
        return float(self.after_K if t >= self.t_step_s else self.before_K)

    def bounds_K(self) -> tuple:
        return (min(self.before_K, self.after_K), max(self.before_K, self.after_K))

    def describe(self) -> dict:
        return {"kind": "step", "before_K": self.before_K, "after_K": self.after_K,
                "t_step_s": self.t_step_s}


@dataclass(frozen=True)
class TableT:
    """Piecewise-linear table: times_s (increasing, s) and temps_K (K), same length >= 1."""
    times_s: tuple
    temps_K: tuple

    def __post_init__(self):
        t = np.asarray(self.times_s, float)
        T = np.asarray(self.temps_K, float)
        if t.ndim != 1 or t.shape != T.shape or len(t) == 0:
            raise SSFInputError("wall temperature table needs equal-length, non-empty time and "
                                f"temperature columns; got {t.shape} and {T.shape}")
        if np.any(np.diff(t) <= 0):
            raise SSFInputError("wall temperature table times must increase strictly")
        if not np.all(T > 0):
            raise SSFInputError("wall temperature table temperatures must be > 0 K")
        object.__setattr__(self, "times_s", tuple(float(v) for v in t))
        object.__setattr__(self, "temps_K", tuple(float(v) for v in T))

    def __call__(self, t: float) -> float:
        return float(np.interp(t, self.times_s, self.temps_K))

    def bounds_K(self) -> tuple:
        return (min(self.temps_K), max(self.temps_K))

    def describe(self) -> dict:
        return {"kind": "table", "points": len(self.times_s), "t_range_s": [self.times_s[0], self.times_s[-1]],
                "T_range_K": list(self.bounds_K())}


def table_from_csv(path) -> TableT:
    """Read `time_s,T_C` or `time_s,T_K` (header required) into a TableT (K)."""
    path = Path(path)
    if not path.exists():
        raise SSFInputError(f"wall temperature file {str(path)!r} does not exist")
    arr = np.genfromtxt(path, delimiter=",", names=True)
    names = arr.dtype.names or ()
    if "time_s" not in names or not ({"T_C", "T_K"} & set(names)):
        raise SSFInputError(f"wall temperature file {path}: header must name time_s and T_C or T_K; "
                            f"got {', '.join(names) or 'none'}")
    t = np.atleast_1d(arr["time_s"])
    T = np.atleast_1d(arr["T_K"]) if "T_K" in names else np.atleast_1d(arr["T_C"]) + ZERO_C_K
    return TableT(tuple(t), tuple(T))


def from_scene(T0_C: float, T1_C: float, t_step_s: float, csv: str | None = None):
    """Scene-edge helper: a CSV table if `csv` is given, else a step (constant if T0 == T1)."""
    if csv:
        return table_from_csv(csv)
    if T0_C == T1_C:
        return ConstantT(T0_C + ZERO_C_K)
    return StepT(T0_C + ZERO_C_K, T1_C + ZERO_C_K, t_step_s)
