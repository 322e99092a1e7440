"""Needle-probe response and the fit of alpha (thesis ch. 5, Figs. 5.3-5.4, Table 5.I).

Contract:
  `frozen_response(n, pairs, wall_ids, pen, alpha, alpha_wall, rate_K_s, dt_h, n_steps)` ->
      (n_steps + 1,) temperature rise (K) of particle `pen` at t = k dt_h, k = 0..n_steps, for a
      bed on a frozen contact list (pairs (P, 2), wall contacts `wall_ids` (W,), wall and bed at
      the same ambient temperature), with the explicit scheme of HeatModule and a constant alpha
      (1/s): theta += dt_h (alpha L theta - alpha_wall theta|walls + rate e_pen). numpy/scipy.
  `fit_alpha(times_s, rise_K, ..., bounds=(1e-4, 0.2))` -> dict(alpha_per_s, rmse_K, ...): the
      constant alpha whose response matches the curve best (least squares, bounded Brent search
      on log alpha); the curve is interpolated on the model's heat-step times.
  `NeedleProbe(pen, rate_K_s, fit_csv=None)`: a PhysicsModule named 'probe' (no fields) that
      records the pen's rise after every heat step of the 'heat' module and, in `summary`, fits
      alpha to `fit_csv` (columns time_s, dT_K) or, without one, to its own curve (a round trip
      that must recover the alpha used); `plots` writes response.csv and plots/probe_response.png.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import SSFInputError
from .base import PhysicsModule


def _laplacian(n, pairs):
    from scipy.sparse import coo_matrix
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    i, j = pairs[:, 0], pairs[:, 1]
    A = coo_matrix((np.ones(2 * len(i)), (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    deg = np.asarray(A.sum(1)).ravel()
    return A, deg


def frozen_response(n, pairs, wall_ids, pen, alpha, alpha_wall, rate_K_s, dt_h, n_steps):
    A, deg = _laplacian(n, pairs)
    wall = np.zeros(n)
    np.add.at(wall, np.asarray(wall_ids, int), 1.0)
    th = np.zeros(n)
    out = np.zeros(n_steps + 1)
    for k in range(n_steps):
        th = th + dt_h * (alpha * (A @ th - deg * th) - alpha_wall * wall * th)
        th[pen] += dt_h * rate_K_s
        out[k + 1] = th[pen]
    return out


def fit_alpha(times_s, rise_K, n, pairs, wall_ids, pen, alpha_wall, rate_K_s, dt_h,
              bounds=(1e-4, 0.2)) -> dict:
    from scipy.optimize import minimize_scalar
    times_s = np.asarray(times_s, float)
    rise_K = np.asarray(rise_K, float)
    if times_s.ndim != 1 or times_s.shape != rise_K.shape or len(times_s) < 3:
        raise SSFInputError("probe curve needs >= 3 points of time_s and dT_K of equal length")
    n_steps = int(math.ceil(times_s.max() / dt_h - 1e-9))
    grid = dt_h * np.arange(n_steps + 1)

    def sse(log_a):
        model = np.interp(times_s, grid, frozen_response(n, pairs, wall_ids, pen, math.exp(log_a),
                                                         alpha_wall, rate_K_s, dt_h, n_steps))
        return float(((model - rise_K) ** 2).sum())

    res = minimize_scalar(sse, bounds=(math.log(bounds[0]), math.log(bounds[1])), method="bounded",
                          options=dict(xatol=1e-7))
    a = math.exp(res.x)
    return dict(alpha_per_s=a, rmse_K=math.sqrt(res.fun / len(times_s)), points=len(times_s),
                evaluations=int(res.nfev), bounds_per_s=list(bounds),
                at_bound=bool(min(abs(a - bounds[0]), abs(a - bounds[1])) < 1e-3 * a))


def read_curve(path) -> tuple:
    path = Path(path)
    if not path.exists():
        raise SSFInputError(f"probe curve file {str(path)!r} does not exist")
    arr = np.genfromtxt(path, delimiter=",", names=True)
    names = arr.dtype.names or ()
    if "time_s" not in names or "dT_K" not in names:
        raise SSFInputError(f"probe curve file {path}: header must name time_s and dT_K; got {names}")
    return np.atleast_1d(arr["time_s"]), np.atleast_1d(arr["dT_K"])


class NeedleProbe(PhysicsModule):
    name = "probe"

    def __init__(self, pen: int, rate_K_s: float, fit_csv: str | None = None, alpha_used=None):
        self.pen, self.rate, self.fit_csv, self.alpha_used = int(pen), float(rate_K_s), fit_csv, alpha_used
        self.times, self.rise = [], []

    @property
    def interval_s(self):
        return None  # after every DEM chunk: records whenever the heat module has stepped

    def build(self, sim) -> None:
        self.heat = sim.model.module("heat")
        if self.heat is None:
            raise SSFInputError("the needle probe needs the 'heat' module in the same scene")

    def initialize(self, sim) -> None:
        self.T0 = float(self.heat.temperatures()[self.pen])
        self.times, self.rise = [0.0], [0.0]

    def update(self, sim, t, dt_module) -> None:
        h = self.heat
        if h.t_int > self.times[-1] + 1e-12:
            self.times.append(h.t_int)
            self.rise.append(float(h.T[self.pen]) - self.T0)

    def fit(self, times, rise) -> dict:
        h = self.heat
        pi, pj = h.cs.pairs()
        wi, wk = h.cs.wall_contacts()
        ex = h.exch.to_numpy()
        walls = wi[ex[wk] == 1]
        return fit_alpha(times, rise, h.n, np.stack([pi, pj], 1), walls, self.pen,
                         h.p.alpha_wall_per_s, self.rate, h.p.dt_h_s)

    def summary(self, sim) -> dict:
        if len(self.times) < 3:
            return dict(note="too short a run to fit alpha (needs >= 3 heat steps)")
        if self.fit_csv:
            t, y = read_curve(self.fit_csv)
            source = str(self.fit_csv)
        else:
            t, y = np.asarray(self.times), np.asarray(self.rise)
            source = "this run's own response (round trip)"
        res = self.fit(t, y)
        pi, pj = self.heat.cs.pairs()
        out = dict(curve=source, heating_rate_K_s=self.rate, final_rise_K=self.rise[-1],
                   duration_s=self.times[-1], fit=res,
                   pen_contacts=int(((pi == self.pen) | (pj == self.pen)).sum()),
                   method="contact set frozen after settling; constant alpha; same explicit scheme")
        if self.alpha_used and not self.fit_csv:   # round trip: the fit must give back alpha
            out["alpha_used_per_s"] = self.alpha_used
            out["alpha_fit_rel_error"] = res["alpha_per_s"] / self.alpha_used - 1
        elif self.alpha_used:
            out["alpha_of_this_run_per_s"] = self.alpha_used
        self._fit = res
        return out

    def plots(self, writer) -> None:
        t, y = np.asarray(self.times), np.asarray(self.rise)
        np.savetxt(writer.dir / "response.csv", np.stack([t, y], 1), delimiter=",",
                   header="time_s,dT_K", comments="")
        from ..io import plots
        ys = {"pen rise (this run)": y}
        fit = getattr(self, "_fit", None)
        if fit is not None:
            h = self.heat
            pi, pj = h.cs.pairs()
            wi, wk = h.cs.wall_contacts()
            walls = wi[h.exch.to_numpy()[wk] == 1]
            n_steps = len(t) - 1
            ys[f"fit alpha = {fit['alpha_per_s']:.4g} 1/s"] = frozen_response(
                h.n, np.stack([pi, pj], 1), walls, self.pen, fit["alpha_per_s"], h.p.alpha_wall_per_s,
                self.rate, h.p.dt_h_s, n_steps)[:len(t)]
        plots.plot_series(writer.dir / "plots" / "probe_response.png", t, ys, "time (s)",
                          "temperature rise of the pen (K)", "needle probe response (Fig. 5.4)")
