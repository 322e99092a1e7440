"""Gas-phase Darcy pressure in the drum cross-section (thesis ch. 7, Eqs. 1-3).

Contract
--------
An M x M grid of square cells covers the cross-section; `kind` (M, M) integer codes, kind[i, j]
with i the x index (column) and j the z index (row, upward):
  OUTSIDE = 0    beyond the drum wall: impermeable (no flow through its faces), not solved;
  BED = 1        unknown pressure;
  HEADSPACE = 2  fixed P = 0 (the outlet);
  INLET = 3      fixed P = P_inlet (the aeration pipe cells).
Grid edges count as OUTSIDE. Pressures are relative (gauge) pressures in Pa, or any unit: the
problem is linear, every result scales with P_inlet.

Equations. Every BED cell i satisfies the 5-point discrete Laplace equation over its
non-OUTSIDE neighbours N(i) (an OUTSIDE neighbour is a no-flow, Neumann face):
  (Eq. 1)  sum_{j in N(i)} (P_i - P_j) = 0,
  (Eq. 2)  P_i = (1 / |N(i)|) sum_{j in N(i)} P_j        (Jacobi form; |N(i)| = 4 inside the bed),
  (Eq. 3)  q_{a->b} = c (P_a - P_b)   m^3/s through the face a|b,
with the face conductance c (m^3/s per unit of P) chosen so that the total flow out of the INLET
cells equals the prescribed aeration Q_total (m^3/s): c = Q_total / sum_faces out of INLET (P_a - P_b).

`solve_pressure(kind, method="amg", tol=1e-10, max_iter=None, P_inlet=1.0, x0=None,
fixed_values=None) -> PressureSolution` solves Eq. 1 for the BED cells:
  "jacobi"  Eq. 2 in a Taichi kernel (float64 ndarrays, ping-pong buffers, 16 sweeps per launch);
  "amg"     pyamg smoothed aggregation as the preconditioner of conjugate gradients on the sparse
            matrix of the BED unknowns (fixed neighbours moved to the right-hand side);
  "direct"  SuperLU (scipy.sparse.linalg.splu, the factorisation behind spsolve): the reference.
`fixed_values` (M, M), optional: the pressures of the HEADSPACE and INLET cells, instead of 0 and
P_inlet (for tests against exact discrete solutions); P_inlet stays the scale of the residual.
`x0` (M, M), optional: initial BED pressures of the iterative methods (default 0).

Stopping rule (jacobi and amg; tol in (0, 1)): stop when BOTH
  residual       = max_BED |sum_{j in N(i)} (P_i - P_j)| / P_inlet, recomputed from the final P, and
  error_estimate = estimated max_BED |P_i - P*_i| / P_inlet (P* the exact discrete solution)
are <= tol. The error estimate is
  jacobi: ||d_k|| rho / (1 - rho), d_k the last sweep's increment (max norm) and rho the observed
          contraction factor (||d_k|| / ||d_k'||)^(1/(k - k')) over the last quarter of the
          iterations (at least 32 sweeps; the largest estimate so far, estimates at round-off
          level excluded); the increment alone understates the error by 1/(1 - rho) ~ M^2. No
          estimate (inf) before 32 sweeps; rho = 1 - 1/(2 M^2) if the increments reach round-off
          level (1e3 eps P_inlet) before any estimate (x0 at the solution). Default max_iter 100 M^2 + 10000
          sweeps (a straight Neumann channel of length M needs about 1.6 M^2 ln(1/(tol (1-rho))));
  amg:    the bound ||e|| <= ||r|| ||A^-1||, rigorous for this M-matrix (A^-1 >= 0, so
          ||A^-1||_inf = max(A^-1 1)); max(A^-1 1) is computed once by AMG-CG to 1 % and inflated
          by 1/(1 - that residual). Default max_iter 200 CG iterations;
  direct: the same bound, with the residual floored at its round-off level 8 eps max|P|.
Not converging within max_iter raises SSFInputError naming max_iter, with the reached residual.
A tol below ~1e-13 may be unreachable in float64.
`PressureSolution.seconds` is wall time without Taichi JIT (the kernels are warmed up first) and
without the common set-up (validation, stencil/matrix assembly); it includes the AMG hierarchy,
the factorisation and the error-estimate work. `work` is in cell-update equivalents: one update of
one BED cell (one row of the matrix, about 5 nonzeros) = 1. jacobi: sweeps x BED cells; amg:
iterations (main and error-estimate solves) x BED cells x (V-cycle complexity + 2 matrix-vector
products); direct: 2 triangular solves x nnz(L + U) / (nnz(A) / BED cells), the factorisation
itself not counted (a lower bound).

`face_flows(kind, P, Q_total) -> Flows`: the flow through every face between two non-OUTSIDE
cells except HEADSPACE-HEADSPACE faces and INLET-INLET faces at equal pressure, oriented downhill
(a -> b with P_a >= P_b; ties: towards HEADSPACE, else from the lower flat index), q >= 0 m^3/s.
Flat cell index = i * M + j. `cell_imbalance(kind, flows)`: in + pipe inflow - out (m^3/s) per
BED and INLET cell (zero for a converged P). `order_downhill(P, kind)`: the BED and INLET cells
by decreasing P (ties by flat index): a topological order of the flow graph for one-sweep upwind
transport. `drum_kind(M, fill)`: the drum-like test domain (disk, bed below a horizontal line,
one INLET cell at the bed centroid).
Input errors raise ssf_taichi.errors.SSFInputError naming the parameter, the value and what is
allowed. No Taichi object exists at import time; the jacobi method needs runtime.init() first.
"""
import bisect
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import taichi as ti

from ..errors import SSFInputError

OUTSIDE, BED, HEADSPACE, INLET = 0, 1, 2, 3
KIND_NAMES = {OUTSIDE: "OUTSIDE", BED: "BED", HEADSPACE: "HEADSPACE", INLET: "INLET"}
METHODS = ("jacobi", "amg", "direct")
EPS = float(np.finfo(np.float64).eps)
JACOBI_PAIRS = 8            # parallel kernel: sweep pairs per launch (16 sweeps)
MAX_BATCH = 2048            # most sweeps between two stop checks
PARALLEL_MIN_CELLS = 65536  # CPU: fewer BED cells run the serial kernel (dispatch costs more)
RHO_MIN_BASE = 32           # shortest baseline (sweeps) of the contraction-factor estimate
AMG_MAX_ITER = 200          # default CG iterations of the amg method
W_TOL = 1e-2                # relative accuracy of max(A^-1 1) for the error bound
_DIRS = ((1, 0), (-1, 0), (0, 1), (0, -1))


@dataclass
class PressureSolution:
    """Result of `solve_pressure`.

    P (M, M) float64: pressure (0 in OUTSIDE and HEADSPACE cells, P_inlet in INLET cells, or
      `fixed_values` there); method; iterations (jacobi: sweeps; amg: CG iterations of the main
      solve; direct: 0); residual: max_BED |sum_j (P_i - P_j)| / P_inlet of the returned P;
      error_estimate: estimated max_BED |P - P*| / P_inlet (see the module docstring); seconds:
      wall time without JIT; work: cell-update equivalents; last_increment: jacobi only, the max
      change of P in the last sweep / P_inlet (NaN otherwise; NOT an error estimate); n_bed:
      number of BED cells."""
    P: np.ndarray
    method: str
    iterations: int
    residual: float
    error_estimate: float
    seconds: float
    work: float
    last_increment: float = math.nan
    n_bed: int = 0

    def as_dict(self) -> dict:
        """JSON-able summary: every field but P, plus M and max P."""
        d = asdict(self)
        d.pop("P")
        d["M"] = int(self.P.shape[0])
        d["P_max"] = float(self.P.max()) if self.P.size else 0.0
        return d


@dataclass
class Flows:
    """Face flows of a pressure field (see `face_flows`). Flat cell index i * M + j.

    a, b (F,) int32: upstream and downstream cell of each face; q (F,) float64 m^3/s >= 0;
    conductance: c, m^3/s per unit of P; inflow (M*M,) m^3/s from the pipe into each INLET cell
    (0 elsewhere; sums to Q_total); outlet_faces (K,) int64: indices of the faces whose downstream
    cell is HEADSPACE (the outlet); outflow_cells (L,) int32: the HEADSPACE cells those faces feed;
    outflow (M*M,) m^3/s into each HEADSPACE cell (sums to Q_total for a converged P); M; Q_total."""
    a: np.ndarray
    b: np.ndarray
    q: np.ndarray
    conductance: float
    inflow: np.ndarray
    outlet_faces: np.ndarray
    outflow_cells: np.ndarray
    outflow: np.ndarray
    M: int
    Q_total: float


# -- validation and geometry ------------------------------------------------------------

def _check_kind(kind) -> np.ndarray:
    """Validated int8 copy of `kind` (see the module docstring for what is refused)."""
    from scipy import ndimage
    a = np.asarray(kind)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 2:
        raise SSFInputError(f"kind must be a square 2D integer array (M, M) with M >= 2; got shape {a.shape}")
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise SSFInputError(f"kind must be an integer array of codes 0 (OUTSIDE), 1 (BED), 2 (HEADSPACE), "
                            f"3 (INLET); got dtype {a.dtype}")
    bad = (a < OUTSIDE) | (a > INLET)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise SSFInputError(f"kind[{i}, {j}] = {a[i, j]}: kind allows only the codes 0 (OUTSIDE), 1 (BED), "
                            f"2 (HEADSPACE), 3 (INLET)")
    k = a.astype(np.int8)
    if not (k == INLET).any():
        raise SSFInputError("kind has no INLET cell (code 3): at least one aeration cell is required")
    if not (k == HEADSPACE).any():
        raise SSFInputError("kind has no HEADSPACE cell (code 2): at least one outlet cell (P = 0) is required")
    lab, n = ndimage.label(k == BED)          # 4-connected groups (the stencil's connectivity)
    if n:
        near = ndimage.binary_dilation((k == HEADSPACE) | (k == INLET))   # cross: face neighbours
        touched = np.unique(lab[near & (lab > 0)])
        lonely = np.setdiff1d(np.arange(1, n + 1), touched)
        if lonely.size:
            cells = np.argwhere(lab == lonely[0])
            i, j = cells[0]
            raise SSFInputError(
                f"kind: the connected group of {len(cells)} BED cells containing cell (i, j) = ({i}, {j}) "
                f"touches neither a HEADSPACE nor an INLET cell, so its pressure is undetermined (singular "
                f"system); every BED group must share a face with a HEADSPACE or INLET cell")
    return k


def _check_field(name: str, v, M: int, mask: np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (M, M):
        raise SSFInputError(f"{name} must be an (M, M) = ({M}, {M}) float array; got shape {a.shape}")
    if not np.isfinite(a[mask]).all():
        i, j = np.argwhere(mask & ~np.isfinite(a))[0]
        raise SSFInputError(f"{name}[{i}, {j}] = {a[i, j]}: {name} must be finite")
    return a


def faces(kind) -> tuple:
    """(a, b) int64 flat indices (a < b) of every face between two non-OUTSIDE cells."""
    k = np.asarray(kind)
    M = k.shape[0]
    ok = k != OUTSIDE
    ii, jj = np.nonzero(ok[:-1, :] & ok[1:, :])
    a1, b1 = ii * M + jj, (ii + 1) * M + jj
    ii, jj = np.nonzero(ok[:, :-1] & ok[:, 1:])
    a2, b2 = ii * M + jj, ii * M + jj + 1
    return np.concatenate([a1, a2]).astype(np.int64), np.concatenate([b1, b2]).astype(np.int64)


def bed_residual(kind, P) -> np.ndarray:
    """(M, M): sum over the non-OUTSIDE neighbours j of (P_i - P_j) for BED cells (Eq. 1), else 0."""
    k = np.asarray(kind)
    P = np.asarray(P, np.float64)
    M = k.shape[0]
    okp = np.zeros((M + 2, M + 2), bool)
    okp[1:-1, 1:-1] = k != OUTSIDE
    Pp = np.zeros((M + 2, M + 2))
    Pp[1:-1, 1:-1] = P
    r = np.zeros((M, M))
    for di, dj in _DIRS:
        sl = (slice(1 + di, M + 1 + di), slice(1 + dj, M + 1 + dj))
        r += np.where(okp[sl], P - Pp[sl], 0.0)
    r[k != BED] = 0.0
    return r


def drum_kind(M: int, fill: float = 1.0 / 3.0, inlet: bool = True) -> np.ndarray:
    """Drum-like domain on an M x M grid: disk of radius M/2 - 1 cells about the grid centre;
    BED below the horizontal grid line that leaves the BED share of the disk closest to `fill`,
    HEADSPACE above it, OUTSIDE beyond the disk; one INLET cell at the rounded BED centroid."""
    if int(M) != M or M < 8:
        raise SSFInputError(f"M must be an integer >= 8; got {M!r}")
    if not (0.0 < fill < 1.0):
        raise SSFInputError(f"fill must be in (0, 1); got {fill!r}")
    M = int(M)
    c, R = (M - 1) / 2.0, M / 2.0 - 1.0
    i, j = np.meshgrid(np.arange(M), np.arange(M), indexing="ij")
    disk = (i - c) ** 2 + (j - c) ** 2 <= R * R
    counts = np.array([(disk & (j < h)).sum() for h in range(M + 1)]) / disk.sum()
    h = int(np.argmin(np.abs(counts - fill)))
    k = np.full((M, M), OUTSIDE, np.int8)
    k[disk] = HEADSPACE
    bed = disk & (j < h)
    k[bed] = BED
    if inlet:
        ci, cj = int(round(i[bed].mean())), int(round(j[bed].mean()))
        k[ci, cj] = INLET
    return k


# -- the linear system of the BED unknowns ------------------------------------------------

def _assemble(k: np.ndarray, Pfix: np.ndarray):
    """(A csr (n, n), rhs (n,), bed flat indices (n,)) of Eq. 1; Pfix holds the fixed values."""
    import scipy.sparse as sp
    M = k.shape[0]
    kf = k.ravel()
    bed = np.flatnonzero(kf == BED)
    n = bed.size
    num = np.full(M * M, -1, np.int64)
    num[bed] = np.arange(n)
    fa, fb = faces(k)
    deg = np.bincount(fa, minlength=M * M) + np.bincount(fb, minlength=M * M)
    rows, cols, vals = [np.arange(n)], [np.arange(n)], [deg[bed].astype(float)]
    both = (kf[fa] == BED) & (kf[fb] == BED)
    ra, rb = num[fa[both]], num[fb[both]]
    rows += [ra, rb]
    cols += [rb, ra]
    vals += [-np.ones(ra.size), -np.ones(ra.size)]
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    rhs = np.zeros(n)
    Pf = Pfix.ravel()
    fixed = (kf == HEADSPACE) | (kf == INLET)
    for u, v in ((fa, fb), (fb, fa)):
        m = (kf[u] == BED) & fixed[v]
        np.add.at(rhs, num[u[m]], Pf[v[m]])
    return A, rhs, bed


# -- Jacobi (Taichi) ----------------------------------------------------------------------

@ti.kernel
def _jacobi_serial(pa: ti.types.ndarray(dtype=ti.f64, ndim=1), pb: ti.types.ndarray(dtype=ti.f64, ndim=1),
                   cells: ti.types.ndarray(dtype=ti.i32, ndim=1), nb: ti.types.ndarray(dtype=ti.i32, ndim=2),
                   inv_deg: ti.types.ndarray(dtype=ti.f64, ndim=1), dmax: ti.types.ndarray(dtype=ti.f64, ndim=1),
                   pairs: ti.i32):
    """2 * pairs Jacobi sweeps (Eq. 2) pa -> pb -> pa ... in one serial loop (CPU: a parallel
    loop costs ~60 us of thread dispatch per sweep, more than a sweep of 20 000 cells); the result
    is in pa, dmax[0] = max |change| of the last sweep. Missing (OUTSIDE) neighbours point at a
    zero sentinel cell, so the sum runs over the non-OUTSIDE neighbours only."""
    n = cells.shape[0]
    ti.loop_config(serialize=True)
    for s in range(pairs):
        for q in range(n):
            pb[cells[q]] = (pa[nb[q, 0]] + pa[nb[q, 1]] + pa[nb[q, 2]] + pa[nb[q, 3]]) * inv_deg[q]
        if s < pairs - 1:
            for q in range(n):
                pa[cells[q]] = (pb[nb[q, 0]] + pb[nb[q, 1]] + pb[nb[q, 2]] + pb[nb[q, 3]]) * inv_deg[q]
        else:
            m = ti.f64(0.0)
            for q in range(n):
                c = cells[q]
                v = (pb[nb[q, 0]] + pb[nb[q, 1]] + pb[nb[q, 2]] + pb[nb[q, 3]]) * inv_deg[q]
                m = ti.max(m, ti.abs(v - pb[c]))
                pa[c] = v
            dmax[0] = m


@ti.kernel
def _jacobi_parallel(pa: ti.types.ndarray(dtype=ti.f64, ndim=1), pb: ti.types.ndarray(dtype=ti.f64, ndim=1),
                     cells: ti.types.ndarray(dtype=ti.i32, ndim=1), nb: ti.types.ndarray(dtype=ti.i32, ndim=2),
                     inv_deg: ti.types.ndarray(dtype=ti.f64, ndim=1), dmax: ti.types.ndarray(dtype=ti.f64, ndim=1),
                     pairs: ti.template()):
    """The same as `_jacobi_serial` with `pairs` (compile-time) parallel sweep pairs, unrolled
    (GPU, or CPU with more than PARALLEL_MIN_CELLS cells)."""
    n = cells.shape[0]
    for _s in ti.static(range(pairs - 1)):
        for q in range(n):
            pb[cells[q]] = (pa[nb[q, 0]] + pa[nb[q, 1]] + pa[nb[q, 2]] + pa[nb[q, 3]]) * inv_deg[q]
        for q in range(n):
            pa[cells[q]] = (pb[nb[q, 0]] + pb[nb[q, 1]] + pb[nb[q, 2]] + pb[nb[q, 3]]) * inv_deg[q]
    for q in range(n):
        pb[cells[q]] = (pa[nb[q, 0]] + pa[nb[q, 1]] + pa[nb[q, 2]] + pa[nb[q, 3]]) * inv_deg[q]
    dmax[0] = 0.0
    for q in range(n):
        c = cells[q]
        v = (pb[nb[q, 0]] + pb[nb[q, 1]] + pb[nb[q, 2]] + pb[nb[q, 3]]) * inv_deg[q]
        ti.atomic_max(dmax[0], ti.abs(v - pb[c]))
        pa[c] = v


def _jacobi_stencil(k: np.ndarray):
    """(cells (n,) int32, nb (n, 4) int32, inv_deg (n,)) with the sentinel index M*M for
    missing neighbours."""
    M = k.shape[0]
    cells = np.flatnonzero(k.ravel() == BED)
    i, j = np.divmod(cells, M)
    nb = np.full((cells.size, 4), M * M, np.int64)
    for d, (di, dj) in enumerate(_DIRS):
        ii, jj = i + di, j + dj
        inside = (ii >= 0) & (ii < M) & (jj >= 0) & (jj < M)
        ok = inside.copy()
        ok[inside] = k[ii[inside], jj[inside]] != OUTSIDE
        nb[ok, d] = ii[ok] * M + jj[ok]
    deg = (nb != M * M).sum(1)
    return cells.astype(np.int32), nb.astype(np.int32), 1.0 / np.maximum(deg, 1)


def _jacobi(k, P0, tol, max_iter, P_inlet, targets, record):
    """Jacobi sweeps from P0 (M, M, fixed values and x0 in place) until the stop rule holds for
    each tolerance of `targets` (descending, ending with tol); appends a dict per target reached
    to `record`. Returns (P, sweeps, residual, error_estimate, seconds, last increment)."""
    from .. import runtime
    arch = runtime.current()["arch"]
    if arch is None:
        raise RuntimeError("ssf_taichi.runtime.init() must be called before solve_pressure(method='jacobi')")
    M = k.shape[0]
    cells, nb, inv_deg = _jacobi_stencil(k)
    n = cells.size
    host = np.zeros(M * M + 1)
    host[:M * M] = P0.ravel()
    pa, pb = ti.ndarray(ti.f64, M * M + 1), ti.ndarray(ti.f64, M * M + 1)
    c_nd, nb_nd = ti.ndarray(ti.i32, n), ti.ndarray(ti.i32, (n, 4))
    id_nd, dm = ti.ndarray(ti.f64, n), ti.ndarray(ti.f64, 1)
    c_nd.from_numpy(cells)
    nb_nd.from_numpy(nb)
    id_nd.from_numpy(inv_deg)
    serial = arch == "cpu" and n < PARALLEL_MIN_CELLS

    def sweep(count):            # `count` (even) sweeps; the last launch sets dm[0]
        if serial:
            _jacobi_serial(pa, pb, c_nd, nb_nd, id_nd, dm, count // 2)
            return
        big, rest = divmod(count, 2 * JACOBI_PAIRS)
        for _ in range(big):
            _jacobi_parallel(pa, pb, c_nd, nb_nd, id_nd, dm, JACOBI_PAIRS)
        for _ in range(rest // 2):
            _jacobi_parallel(pa, pb, c_nd, nb_nd, id_nd, dm, 1)

    sweep(2 * JACOBI_PAIRS + 2)      # JIT warm-up (every kernel variant), outside the clock,
    float(dm[0])                     # and of the read-backs used inside the loop
    pa.to_numpy()
    pa.from_numpy(host)
    pb.from_numpy(host)
    ti.sync()
    scale = P_inlet
    floor = 1e3 * EPS * max(float(np.abs(P0).max()), P_inlet)   # increments at round-off level
    its, hist_k, hist_d = 0, [0], [math.inf]
    rho_max = None
    d = err = resid = math.inf
    P = P0
    t_idx = 0
    t0 = time.perf_counter()
    while True:
        left = max_iter - its
        if left < 2:
            P = pa.to_numpy()[:M * M].reshape(M, M)
            resid = float(np.abs(bed_residual(k, P)).max()) / scale
            raise SSFInputError(
                f"max_iter = {max_iter} Jacobi sweeps reached before convergence: residual {resid:.3g}, "
                f"error estimate {err / scale:.3g} (tol {tol:g}); raise max_iter (default 100 M^2 + 10000) "
                f"or use method='amg'")
        # check every 1/16 of the sweeps so far (16 .. 2048): at most ~6 % overshoot
        count = min(left, max(2 * JACOBI_PAIRS, min(MAX_BATCH, its // 16))) // 2 * 2
        sweep(count)
        its += count
        d = float(dm[0])
        hist_k.append(its)
        hist_d.append(d)
        # contraction factor over the last quarter of the sweeps (at least RHO_MIN_BASE)
        pos = bisect.bisect_right(hist_k, its - max(RHO_MIN_BASE, its // 4)) - 1
        if d == 0.0:
            err = 0.0
        elif pos >= 1 and hist_d[pos] > 0:
            rho = (d / hist_d[pos]) ** (1.0 / (its - hist_k[pos]))
            if d > floor and rho < 1.0:
                rho_max = rho if rho_max is None else max(rho, rho_max)
            if rho_max is not None:
                r_use = rho_max
            elif d <= floor:          # at round-off before rho could be measured (x0 ~ solution)
                r_use = 1.0 - 1.0 / (2.0 * M * M)
            else:
                r_use = 1.0
            err = math.inf if r_use >= 1.0 else d * r_use / (1.0 - r_use)
        t = targets[t_idx] * scale
        if err <= t and 4.0 * d <= t:       # candidate: confirm with the true residual
            P = pa.to_numpy()[:M * M].reshape(M, M)
            resid = float(np.abs(bed_residual(k, P)).max())
            while t_idx < len(targets) and resid <= targets[t_idx] * scale and err <= targets[t_idx] * scale:
                record.append(dict(tol=targets[t_idx], iterations=its, seconds=time.perf_counter() - t0,
                                   residual=resid / scale, error_estimate=err / scale,
                                   last_increment=d / scale, P=P.copy()))
                t_idx += 1
            if t_idx == len(targets):
                break
    seconds = time.perf_counter() - t0
    return P, its, resid / scale, err / scale, seconds, d / scale, n


# -- AMG-preconditioned CG and the error bound --------------------------------------------------

def _pcg(A, b, x, Mp, r_stop, max_iter):
    """Preconditioned CG until max|b - A x| <= r_stop (true residual, every iteration).
    Returns (x, iterations, max |residual|); the caller checks convergence."""
    r = b - A @ x
    rn = float(np.abs(r).max()) if r.size else 0.0
    its = 0
    if rn <= r_stop:
        return x, its, rn
    z = Mp @ r
    p = z.copy()
    rz = float(r @ z)
    while its < max_iter:
        Ap = A @ p
        pAp = float(p @ Ap)
        if pAp <= 0:
            break
        alpha = rz / pAp
        x = x + alpha * p
        r = b - A @ x
        its += 1
        rn = float(np.abs(r).max())
        if rn <= r_stop:
            break
        z = Mp @ r
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, its, rn


def _amg(k, Pfix, x0b, tol, max_iter, P_inlet):
    import pyamg
    A, rhs, bed = _assemble(k, Pfix)
    n = bed.size
    t0 = time.perf_counter()
    ml = pyamg.smoothed_aggregation_solver(A, symmetry="symmetric")
    Mp = ml.aspreconditioner(cycle="V")
    W, w_its, w_res = _pcg(A, np.ones(n), np.zeros(n), Mp, W_TOL, max_iter)
    if w_res > W_TOL:
        raise SSFInputError(f"max_iter = {max_iter} AMG-CG iterations reached while bounding ||A^-1|| "
                            f"(residual {w_res:.3g}); raise max_iter")
    w_max = float(W.max()) / (1.0 - w_res)
    r_stop = tol * P_inlet / max(1.0, w_max)
    x, its, rn = _pcg(A, rhs, x0b.copy(), Mp, r_stop, max_iter)
    seconds = time.perf_counter() - t0
    if rn > r_stop:
        raise SSFInputError(f"max_iter = {max_iter} AMG-CG iterations reached before convergence: residual "
                            f"{rn / P_inlet:.3g}, error bound {rn * w_max / P_inlet:.3g} (tol {tol:g}); raise max_iter")
    work = (its + w_its) * n * (ml.cycle_complexity() + 2.0)
    return x, bed, its, w_max, seconds, work


def _direct(k, Pfix):
    from scipy.sparse.linalg import splu
    A, rhs, bed = _assemble(k, Pfix)
    n = bed.size
    t0 = time.perf_counter()
    lu = splu(A.tocsc())
    x = lu.solve(rhs)
    W = lu.solve(np.ones(n))
    seconds = time.perf_counter() - t0
    work = 2.0 * (lu.L.nnz + lu.U.nnz) / (A.nnz / n)
    return x, bed, float(W.max()), seconds, work


# -- public solver ------------------------------------------------------------------------------

def _prepare(kind, method, tol, max_iter, P_inlet, x0, fixed_values):
    if method not in METHODS:
        raise SSFInputError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    k = _check_kind(kind)
    M = k.shape[0]
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise SSFInputError(f"tol must be a number in (0, 1); got {tol!r}") from None
    if not (0.0 < tol < 1.0):
        raise SSFInputError(f"tol must be in (0, 1) (relative to P_inlet); got {tol!r}")
    try:
        P_inlet = float(P_inlet)
    except (TypeError, ValueError):
        raise SSFInputError(f"P_inlet must be a finite number > 0; got {P_inlet!r}") from None
    if not math.isfinite(P_inlet) or P_inlet <= 0:
        raise SSFInputError(f"P_inlet must be finite and > 0 (relative pressure of the INLET cells); got {P_inlet!r}")
    if max_iter is not None and (isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1):
        raise SSFInputError(f"max_iter must be a positive integer or None (default); got {max_iter!r}")
    fixed = (k == HEADSPACE) | (k == INLET)
    if fixed_values is None:
        Pfix = np.where(k == INLET, P_inlet, 0.0)
    else:
        Pfix = np.where(fixed, _check_field("fixed_values", fixed_values, M, fixed), 0.0)
    P0 = Pfix.copy()
    if x0 is not None:
        P0[k == BED] = _check_field("x0", x0, M, k == BED)[k == BED]
    return k, M, tol, P_inlet, Pfix, P0


def solve_pressure(kind, method: str = "amg", tol: float = 1e-10, max_iter=None, P_inlet: float = 1.0,
                   x0=None, fixed_values=None) -> PressureSolution:
    """Relative gas pressure of the BED cells (Eq. 1) by `method` ('jacobi', 'amg', 'direct');
    see the module docstring for the stop rule, the error estimates and `work`."""
    k, M, tol, P_inlet, Pfix, P0 = _prepare(kind, method, tol, max_iter, P_inlet, x0, fixed_values)
    n_bed = int((k == BED).sum())
    if n_bed == 0:
        return PressureSolution(P0, method, 0, 0.0, 0.0, 0.0, 0.0, n_bed=0)
    if method == "jacobi":
        mi = int(max_iter) if max_iter is not None else 100 * M * M + 10000
        P, its, resid, err, secs, d, _ = _jacobi(k, P0, tol, mi, P_inlet, [tol], [])
        return PressureSolution(P, method, its, resid, err, secs, float(its) * n_bed, d, n_bed)
    P = P0.copy()
    Pf = P.ravel()
    if method == "amg":
        mi = int(max_iter) if max_iter is not None else AMG_MAX_ITER
        x, bed, its, w_max, secs, work = _amg(k, Pfix, P0.ravel()[k.ravel() == BED], tol, mi, P_inlet)
        Pf[bed] = x
        resid = float(np.abs(bed_residual(k, P)).max())
        return PressureSolution(P, method, its, resid / P_inlet, resid * w_max / P_inlet, secs, work,
                                n_bed=n_bed)
    x, bed, w_max, secs, work = _direct(k, Pfix)
    Pf[bed] = x
    resid = float(np.abs(bed_residual(k, P)).max())
    r_eff = max(resid, 8.0 * EPS * float(np.abs(P).max()))
    return PressureSolution(P, method, 0, resid / P_inlet, r_eff * w_max / P_inlet, secs, work, n_bed=n_bed)


def jacobi_checkpoints(kind, tols, max_iter=None, P_inlet: float = 1.0, x0=None, fixed_values=None):
    """One Jacobi run recording the state when the stop rule first holds for each tolerance of
    `tols` (any order; run to the smallest). Returns (list of dicts tol, iterations, seconds
    (since the clock started, JIT excluded), residual, error_estimate, last_increment, P;
    capped: None, or the SSFInputError message when max_iter stopped the run first)."""
    tols = sorted((float(t) for t in tols), reverse=True)
    if not tols:
        raise SSFInputError("tols must hold at least one tolerance in (0, 1)")
    k, M, tol, P_inlet, Pfix, P0 = _prepare(kind, "jacobi", tols[-1], max_iter, P_inlet, x0, fixed_values)
    for t in tols:
        if not (0.0 < t < 1.0):
            raise SSFInputError(f"tols must lie in (0, 1); got {t!r}")
    mi = int(max_iter) if max_iter is not None else 100 * M * M + 10000
    record = []
    try:
        _jacobi(k, P0, tol, mi, P_inlet, tols, record)
    except SSFInputError as e:
        if "max_iter" not in str(e):
            raise
        return record, str(e)
    return record, None


# -- flows ----------------------------------------------------------------------------------

def face_flows(kind, P, Q_total: float) -> Flows:
    """Downhill face flows q = c (P_a - P_b) >= 0 (Eq. 3), c such that the INLET cells deliver
    Q_total m^3/s (see `Flows`)."""
    k = _check_kind(kind)
    M = k.shape[0]
    P = _check_field("P", P, M, k != OUTSIDE)
    try:
        Q = float(Q_total)
    except (TypeError, ValueError):
        raise SSFInputError(f"Q_total must be a finite flow >= 0 m^3/s; got {Q_total!r}") from None
    if not math.isfinite(Q) or Q < 0:
        raise SSFInputError(f"Q_total must be finite and >= 0 m^3/s; got {Q_total!r}")
    kf, Pf = k.ravel(), np.where(k != OUTSIDE, P, 0.0).ravel()
    fa, fb = faces(k)
    ka, kb = kf[fa], kf[fb]
    keep = ~((ka == HEADSPACE) & (kb == HEADSPACE)) & ~((ka == INLET) & (kb == INLET) & (Pf[fa] == Pf[fb]))
    fa, fb = fa[keep], fb[keep]
    dP = Pf[fa] - Pf[fb]
    swap = (dP < 0) | ((dP == 0) & (kf[fa] == HEADSPACE))
    a = np.where(swap, fb, fa)
    b = np.where(swap, fa, fb)
    dp = np.abs(dP)
    S = float(dp[kf[a] == INLET].sum() - dp[kf[b] == INLET].sum())
    if Q == 0.0:
        c = 0.0
    elif not S > 0:
        raise SSFInputError(f"Q_total = {Q:g} m^3/s cannot be delivered: no pressure drop out of the INLET "
                            f"cells (no INLET cell is connected to a HEADSPACE cell, or P is not a solution)")
    else:
        c = Q / S
    q = c * dp
    N = M * M
    inflow = np.zeros(N)
    inl = kf == INLET
    inflow[inl] = (np.bincount(a, q, N) - np.bincount(b, q, N))[inl]
    outlet = np.flatnonzero(kf[b] == HEADSPACE)
    outflow = np.bincount(b[outlet], q[outlet], N)
    return Flows(a.astype(np.int32), b.astype(np.int32), q, c, inflow, outlet.astype(np.int64),
                 np.unique(b[outlet]).astype(np.int32), outflow, M, Q)


def cell_imbalance(kind, flows: Flows) -> np.ndarray:
    """(M*M,) m^3/s: inflow through faces + pipe inflow - outflow through faces, for every BED and
    INLET cell (0 for the other cells); zero for a converged pressure field."""
    k = np.asarray(kind)
    N = k.size
    imb = np.bincount(flows.b, flows.q, N) + flows.inflow - np.bincount(flows.a, flows.q, N)
    kf = k.ravel()
    imb[(kf != BED) & (kf != INLET)] = 0.0
    return imb


def order_downhill(P, kind) -> np.ndarray:
    """(n,) int32 flat indices of the BED and INLET cells by decreasing P (ties: increasing flat
    index, the tie rule of `face_flows`): every face runs from an earlier cell to a later one or
    into HEADSPACE, so one sweep in this order solves upwind steady transport."""
    k = np.asarray(kind)
    Pf = np.asarray(P, np.float64).ravel()
    kf = k.ravel()
    cells = np.flatnonzero((kf == BED) | (kf == INLET))
    return cells[np.argsort(-Pf[cells], kind="stable")].astype(np.int32)
