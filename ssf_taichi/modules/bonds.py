"""Hyphal bonds between grains and their breakage (thesis ch. 6, docs/model.md section 7).

Contract: `BondModule(BondParams(...))` is a PhysicsModule named 'bonds' that adds one force
term (`BondForce`) to the DEM step. A scene without it allocates no bond field.
- Creation: at `create_at_s` (default 0: from the model's initial positions) a bond joins every
  grain pair whose surface gap |x_i - x_j| - r_i - r_j is <= `gap_m` (overlapping pairs
  included). Grain-geometry bonds are not made (the thesis bonds grains only).
- Strength: F_t per bond ~ Normal(mean, sd_fraction x mean), drawn with numpy's default_rng(seed)
  in bond order (pairs sorted by (i, j)); a draw <= 0 is drawn again (a truncated normal).
- Force (N, along the line of centres, attractive): F = F_t * gap / gap_m for 0 < gap <= gap_m,
  none at gap <= 0 (the normal contact law acts there), equal and opposite on the two grains, no
  torque. A bond whose gap exceeds gap_m at the start of a step breaks for good: its force is
  off from that step on, its breaking time (s) is recorded, and it never re-forms.
- Per-bond state in Taichi fields (bonds.ij: the grain pair, int32; bonds.kr: k_b = F_t / gap_m
  in N/m, negative once broken, and r_i + r_j in m; bonds.t_break s, -1 while alive), sized by
  the bonds created (exact when created at t = 0, otherwise `capacity` or a packing bound);
  memory (32 bytes per bond) and cost are proportional to the bonds.
- Time step: the bond is a spring of stiffness k_b = F_t / gap_m; `dt_limit` returns t_b/50,
  t_b = pi sqrt(m_eff / k_b) the half period of a bonded pair at the strongest strength expected
  (mean + 4 sd), so the automatic dt (half of every limit) is at most t_b/100, like the contact
  rule t_n/100.
- Metrics (every sample): bonds_alive, bonds_broken, bonds_frac_single / _small / _large /
  _aggregated (fractions of grains), bonds_largest (grains), bonds_n_small, bonds_n_large.
  Summary: bonds created, alive, broken, the realised strength mean and sd, the final metrics.
  particle_values: 'aggregate_class' (0 single, 1 small, 2 large) and 'aggregate_size'.
In the parallel kernel the bond loop adds its forces with atomics (last-bit differences between
runs, like every parallel reduction); the serial kernel is reproducible to the bit.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass

import numpy as np
import taichi as ti

from ..analysis.aggregates import CLASS_NAMES, aggregate_stats, classify, components
from ..errors import SSFInputError
from ..forces import ForceTerm
from .base import PhysicsModule

#: colours of the aggregate classes in frames (thesis Fig. 6.8: single blue, large red)
CLASS_RGB = np.array([[0.12, 0.33, 0.75],    # single
                      [0.95, 0.70, 0.10],    # small (2-20): amber
                      [0.85, 0.10, 0.10]])   # large (> 20)
#: a strength this many sd above the mean bounds the bond stiffness used for the time step
SD_BOUND = 4.0
#: bytes of bond state per bond (i, j int32; k_b, r_i + r_j real; t_break float64)
BYTES_PER_BOND = 4 + 4 + 8 + 8 + 8


@dataclass(frozen=True)
class BondParams:
    """Hyphal bond parameters (SI).

    mean_strength_N: mean tensile strength F_t of a bond, N (thesis: 9.4-65 mN; 18.9 mN).
    sd_fraction: standard deviation as a fraction of the mean (thesis "a variance of 10%",
      read as sd = 10 % of the mean: docs/model.md section 7.2), in [0, 1].
    gap_m: largest surface gap at which a bond forms and beyond which it breaks, m (thesis 1 mm);
      0 < gap_m <= one grain diameter.
    create_at_s: simulated time of creation, s (0: from the initial positions).
    seed: seed of the strength draws.
    capacity: most bonds that a later creation may make (0: a packing bound); ignored at t = 0.
    """
    mean_strength_N: float = 18.9e-3
    sd_fraction: float = 0.1
    gap_m: float = 1e-3
    create_at_s: float = 0.0
    seed: int = 0
    capacity: int = 0

    def __post_init__(self):
        m = self.mean_strength_N
        if not (isinstance(m, (int, float)) and math.isfinite(m) and 0 < m <= 10.0):
            raise SSFInputError(f"bond mean_strength = {m!r} N is not allowed; allowed: 0 < "
                                "mean_strength <= 10 N (finite; thesis 9.4e-3 to 65e-3 N)")
        sd = self.sd_fraction
        if not (isinstance(sd, (int, float)) and math.isfinite(sd) and 0 <= sd <= 1):
            raise SSFInputError(f"bond sd_fraction = {sd!r} is not allowed; allowed: 0 <= "
                                "sd_fraction <= 1 (a fraction of the mean strength)")
        g = self.gap_m
        if not (isinstance(g, (int, float)) and math.isfinite(g) and g > 0):
            raise SSFInputError(f"bond gap = {g!r} m is not allowed; allowed: 0 < gap <= one "
                                "grain diameter (thesis 1e-3 m)")
        if not (math.isfinite(self.create_at_s) and self.create_at_s >= 0):
            raise SSFInputError(f"bond create_at = {self.create_at_s!r} s; allowed: >= 0 s")
        if not self.capacity >= 0:
            raise SSFInputError(f"bond capacity = {self.capacity!r}; allowed: >= 0 (0 = automatic)")

    @property
    def max_strength_N(self) -> float:
        return self.mean_strength_N * (1.0 + SD_BOUND * self.sd_fraction)


def find_pairs(x: np.ndarray, radius: np.ndarray, gap_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Grain pairs (i < j, sorted) whose surface gap is <= gap_m: (i, j) int arrays."""
    from scipy.spatial import cKDTree
    x = np.asarray(x, float)
    r = np.asarray(radius, float)
    if len(x) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    p = cKDTree(x).query_pairs(2 * r.max() + gap_m, output_type="ndarray")
    if not len(p):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    p = np.sort(p, axis=1)
    gap = np.linalg.norm(x[p[:, 0]] - x[p[:, 1]], axis=1) - r[p[:, 0]] - r[p[:, 1]]
    p = p[gap <= gap_m]
    p = p[np.lexsort((p[:, 1], p[:, 0]))]
    return p[:, 0].astype(np.int64), p[:, 1].astype(np.int64)


def draw_strengths(n: int, mean: float, sd_fraction: float, seed: int) -> np.ndarray:
    """n tensile strengths (N) ~ Normal(mean, sd_fraction mean), draws <= 0 drawn again."""
    rng = np.random.default_rng(seed)
    sd = sd_fraction * mean
    out = rng.normal(mean, sd, n) if sd > 0 else np.full(n, float(mean))
    bad = out <= 0
    while bad.any():
        out[bad] = rng.normal(mean, sd, int(bad.sum()))
        bad = out <= 0
    return out


def packing_bound(n: int, dim: int, r_min: float, gap_m: float) -> int:
    """Most bonds n grains can have: each grain's partners fit (at the densest packing) in the
    shell between the contact distance and 2 r + gap around it."""
    if n == 0:
        return 0
    outer = (3 * r_min + gap_m) / r_min
    dense = 0.9069 if dim == 2 else 0.7405
    z = dense * (outer ** dim - 1.0)
    return int(math.ceil(n * z / 2))


def _available_bytes() -> int | None:
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


@ti.data_oriented
class BondForce(ForceTerm):
    """The bond force term; `capacity` bonds of state (see the module docstring)."""
    name = "bonds"

    def __init__(self, params: BondParams, capacity: int):
        self.p = params
        self.capacity = int(capacity)

    def bind(self, sim):
        super().bind(sim)
        s = self.s
        size = max(self.capacity, 1)
        # two streams per bond (the bond loop is memory-bound): the grain pair, and (k_b, r_i + r_j)
        # with k_b = F_t / gap_m in N/m, negative once broken
        self.ij = s.add("bonds", "ij", ti.i32, 2, size=size)
        self.kr = s.add("bonds", "kr", s.real, 2, size=size)
        self.t_break = s.add("bonds", "t_break", ti.f64, size=size)
        self.nb = ti.field(ti.i32, ())
        self.count = 0
        self._gap = float(self.p.gap_m)

    def nbytes(self) -> int:
        return max(self.capacity, 1) * BYTES_PER_BOND

    def write(self, i: np.ndarray, j: np.ndarray, strength: np.ndarray) -> None:
        """Store created bonds (host arrays; strengths N, > 0) in the fields; all alive,
        t_break = -1."""
        k = len(i)
        if k > self.capacity:
            raise SSFInputError(f"{k} bonds do not fit the bond capacity {self.capacity}; allowed: "
                                f"capacity >= {k} (BondParams.capacity)")
        size = max(self.capacity, 1)
        radius = self.s.radius.to_numpy()
        i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
        ij = np.zeros((size, 2), np.int32)
        ij[:k, 0], ij[:k, 1] = i, j
        kr = np.zeros((size, 2))
        kr[:k, 0] = np.asarray(strength, float) / self._gap
        kr[:k, 1] = radius[i] + radius[j]
        tb = np.full(size, -1.0)
        self.ij.from_numpy(ij)
        self.kr.from_numpy(kr)
        self.t_break.from_numpy(tb)
        self.nb[None] = k
        self.count = k

    @ti.func
    def apply(self, t, dt):
        s = self.s
        g = self._gap
        for k in range(self.nb[None]):
            kr = self.kr[k]
            if kr[0] > 0:                                   # alive
                ij = self.ij[k]
                dx = s.x[ij[0]] - s.x[ij[1]]
                d2 = dx.norm_sqr()
                rs = kr[1]
                if d2 > (rs + g) * (rs + g):                # gap beyond gap_m: breaks for good
                    self.kr[k][0] = -kr[0]
                    self.t_break[k] = t
                elif d2 > rs * rs:                          # stretched: F_t gap / gap_m, attractive
                    dist = ti.sqrt(d2)
                    fb = (kr[0] * (dist - rs) / dist) * dx  # along n (from j to i)
                    s.f[ij[0]] -= fb
                    s.f[ij[1]] += fb

    def host(self) -> dict:
        """Host copies of the created bonds: i, j, strength (N), alive (bool), t_break (s)."""
        k = self.count
        ij = self.ij.to_numpy()[:k]
        kr = self.kr.to_numpy()[:k]
        return dict(i=ij[:, 0], j=ij[:, 1], strength=np.abs(kr[:, 0]) * self._gap, alive=kr[:, 0] > 0,
                    t_break=self.t_break.to_numpy()[:k])


class BondModule(PhysicsModule):
    """Hyphal bonds (see the module docstring)."""
    name = "bonds"
    #: legend labels of the aggregate classes (particle value aggregate_class, colours CLASS_RGB)
    class_names = ("single", "small (2-20)", "large (> 20)")

    def __init__(self, params: BondParams | None = None):
        self.p = params or BondParams()
        self.term = None
        self.created = False

    # -- set-up ----------------------------------------------------------------------------
    def force_terms(self, model) -> list:
        """Checks the gap against the grains, sizes the bond state and makes the force term."""
        p = self.p
        n = model.n_grains
        d_min = 2 * float(model.radius.min()) if n else math.inf
        if p.gap_m > d_min:
            raise SSFInputError(f"bond gap = {p.gap_m} m is above one grain diameter ({d_min:.4g} m); "
                                f"allowed: 0 < gap <= {d_min:.4g} m")
        if p.create_at_s == 0:
            self._pairs = find_pairs(model.x, model.radius, p.gap_m)
            cap = len(self._pairs[0])
        else:
            self._pairs = None
            cap = p.capacity or packing_bound(n, model.dim, float(model.radius.min()) if n else 1.0, p.gap_m)
        need = cap * BYTES_PER_BOND
        avail = _available_bytes()
        if avail is not None and need > avail // 2:
            raise SSFInputError(f"{cap} bonds need {need / 2**30:.3g} GiB, more than half the free "
                                f"memory ({avail / 2**30:.3g} GiB); allowed: a smaller bond gap "
                                "(gap), fewer grains, or a bond capacity that fits")
        self.term = BondForce(p, cap)
        self.created = False
        return [self.term]

    def dt_limit(self, material) -> float | None:
        k_b = self.p.max_strength_N / self.p.gap_m
        m_eff = material.mass / 2
        return math.pi * math.sqrt(m_eff / k_b) / 50.0

    def build(self, sim) -> None:
        self.n = sim.n

    def initialize(self, sim) -> None:
        if self.p.create_at_s == 0:
            self._create(*self._pairs)

    @property
    def updates(self) -> bool:
        return self.p.create_at_s > 0       # created at t = 0: all the work is in the force term

    @property
    def interval_s(self) -> float | None:
        return self.p.create_at_s if self.p.create_at_s > 0 else None

    def update(self, sim, t: float, dt_module: float) -> None:
        if not self.created and t >= self.p.create_at_s - 0.5 * sim.dt:
            x = sim.state()["x"]
            self._create(*find_pairs(x, sim.model.radius, self.p.gap_m))

    def _create(self, i, j) -> None:
        p = self.p
        self.term.write(i, j, draw_strengths(len(i), p.mean_strength_N, p.sd_fraction, p.seed))
        self.created = True

    # -- read-out --------------------------------------------------------------------------
    def bonds(self) -> dict:
        """Host copies of every created bond (see BondForce.host); empty before creation."""
        if not self.created:
            z = np.zeros(0)
            return dict(i=z.astype(int), j=z.astype(int), strength=z, alive=z.astype(bool), t_break=z)
        return self.term.host()

    def _aggregates(self, sim):
        """(bonds, aggregate statistics, aggregate size per grain) now (not cached: a force
        evaluation outside the step, compute_forces, may break bonds too)."""
        b = self.bonds()
        live = b["alive"]
        lab = components(sim.n, b["i"][live], b["j"][live])
        return b, aggregate_stats(sim.n, b["i"][live], b["j"][live], labels=lab), lab[1]

    def metrics(self, sim) -> dict:
        b, st, _size = self._aggregates(sim)
        alive = int(b["alive"].sum())
        out = dict(bonds_alive=alive, bonds_broken=int(len(b["alive"]) - alive))
        for k in ("frac_single", "frac_small", "frac_large", "frac_aggregated"):
            out[f"bonds_{k}"] = st[k]
        out.update(bonds_largest=st["largest"], bonds_n_small=st["n_small"], bonds_n_large=st["n_large"])
        return out

    def summary(self, sim) -> dict:
        b, st, _size = self._aggregates(sim)
        s = b["strength"]
        alive = int(b["alive"].sum())
        return dict(params=asdict(self.p), created=bool(self.created), bonds_created=int(len(s)),
                    bonds_alive=alive, bonds_broken=int(len(s) - alive),
                    strength_mean_N=float(s.mean()) if len(s) else None,
                    strength_sd_N=float(s.std(ddof=1)) if len(s) > 1 else None,
                    bonds_per_grain=float(len(s) / sim.n) if sim.n else None,
                    final=st, memory_bytes=self.nbytes())

    def particle_values(self, sim) -> dict:
        _b, _st, size = self._aggregates(sim)
        return dict(aggregate_class=classify(size), aggregate_size=size)

    def segments(self, sim) -> np.ndarray:
        """Live bonds as line segments (B, 2, dim) between grain centres, m (for frames)."""
        b, _st, _size = self._aggregates(sim)
        x = sim.state()["x"]
        live = b["alive"]
        return np.stack([x[b["i"][live]], x[b["j"][live]]], axis=1)

    def nbytes(self) -> int:
        return self.term.nbytes() if self.term is not None else 0

    def plots(self, writer) -> None:
        from ..io import plots
        rot = writer.column("rotations")
        x, xl = (rot, "rotations (-)") if np.isfinite(rot).any() else (writer.column("time_s"), "time (s)")
        ys = {f"{CLASS_NAMES[c]}": writer.column(f"bonds_frac_{CLASS_NAMES[c]}") for c in (1, 2)}
        ys["aggregated (small + large)"] = writer.column("bonds_frac_aggregated")
        if not len(x) or not np.isfinite(ys["aggregated (small + large)"]).any():
            return
        plots.plot_series(writer.dir / "plots" / "aggregates.png", x, ys, xl,
                          "fraction of grains (-)", f"aggregates (small 2-20 grains, large > 20), "
                          f"mean strength {self.p.mean_strength_N * 1e3:.3g} mN")
        plots.plot_series(writer.dir / "plots" / "bonds_alive.png", x,
                          {"bonds alive": writer.column("bonds_alive")}, xl, "bonds (-)", "live bonds")
