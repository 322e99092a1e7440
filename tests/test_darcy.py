"""Gas-phase Darcy pressure solver (ssf_taichi/twophase/darcy.py; thesis ch. 7, Eqs. 1-3).

Exact discrete solutions (rectangle with discrete-harmonic boundary data, Neumann channel),
the logarithmic point-source profile in a disk, flow conservation on the drum-like domain, the
honesty of the Jacobi stop rule, the refusals, and the downhill order. Jacobi runs only on grids
with M <= 48.
"""
import math

import numpy as np
import pytest

from ssf_taichi.errors import SSFInputError
from ssf_taichi.twophase import darcy as D
from ssf_taichi.twophase.darcy import BED, HEADSPACE, INLET, OUTSIDE

ITER_TOL = {"jacobi": 1e-9, "amg": 1e-9, "direct": 1e-12}


def rectangle(n=20, m=14):
    """BED cells i = 1..n, j = 1..m inside a ring of fixed cells carrying the discrete-harmonic
    P_ij = sin(pi i/(n+1)) sinh(kappa j)/sinh(kappa (m+1)), cosh(kappa) = 2 - cos(pi/(n+1)):
    P_{i+-1,j} sums to 2 cos(pi/(n+1)) P and P_{i,j+-1} to 2 cosh(kappa) P, so 4 P exactly."""
    M = max(n, m) + 2
    kappa = math.acosh(2.0 - math.cos(math.pi / (n + 1)))
    i, j = np.meshgrid(np.arange(M), np.arange(M), indexing="ij")
    exact = np.sin(np.pi * i / (n + 1)) * np.sinh(kappa * j) / math.sinh(kappa * (m + 1))
    kind = np.full((M, M), OUTSIDE, np.int8)
    ring = (i <= n + 1) & (j <= m + 1)
    kind[ring] = HEADSPACE
    kind[(i >= 1) & (i <= n) & (j >= 1) & (j <= m)] = BED
    kind[(i >= 1) & (i <= n) & (j == m + 1)] = INLET
    exact[~ring] = 0.0
    return kind, exact


@pytest.mark.parametrize("method", ["jacobi", "amg", "direct"])
def test_rectangle_matches_exact_discrete_solution(ti_cpu, method):
    kind, exact = rectangle()
    s = D.solve_pressure(kind, method, tol=1e-11, fixed_values=exact)
    err = np.abs(s.P - exact)[kind == BED].max()
    assert err <= ITER_TOL[method]
    assert s.residual <= (1e-11 if method != "direct" else 1e-14)
    assert np.array_equal(s.P[kind != BED], exact[kind != BED])   # fixed cells keep their values
    assert s.seconds >= 0 and s.work > 0 and s.n_bed == 20 * 14
    assert s.as_dict()["M"] == kind.shape[0] and "P" not in s.as_dict()


@pytest.mark.parametrize("method", ["jacobi", "amg", "direct"])
def test_channel_with_neumann_walls_is_linear(ti_cpu, method):
    """Inlet column at P = 1 (i = 0), headspace column (i = M-1), OUTSIDE rows top and bottom:
    the no-flow faces leave the exact solution P = 1 - i/(M-1)."""
    M = 16
    kind = np.full((M, M), BED, np.int8)
    kind[:, 0] = kind[:, M - 1] = OUTSIDE
    kind[0, 1:M - 1] = INLET
    kind[M - 1, 1:M - 1] = HEADSPACE
    s = D.solve_pressure(kind, method, tol=1e-11)
    exact = np.broadcast_to((1.0 - np.arange(M) / (M - 1))[:, None], (M, M))
    assert np.abs(s.P - exact)[kind == BED].max() <= ITER_TOL[method]
    assert np.all(s.P[kind == OUTSIDE] == 0.0)


def test_point_source_in_disk_is_logarithmic():
    """BED disk of radius R = 40 cells (M = 96), a HEADSPACE ring outside it, one INLET cell at
    the centre. Continuum: P(r1) - P(r2) = B ln(r2/r1) with B = Q / (2 pi c) (lattice units,
    c the face conductance), so the ratio (P(r1) - P(r2)) / ln(r2/r1) must equal B for every
    radius pair. P and ln r are averaged over annulus bins of width 1 cell.
    Expected discretisation error: (1) lattice anisotropy near the source, the 5-point Green's
    function deviates from the log by (S/24 pi) cos(4 theta)/r^2 (S = Q/c = 1.18 here), i.e.
    < 1e-3 at r = 4, 0.6 % of B ln(10/4) even without angular averaging; (2) the staircase rim
    (radius error <= 0.5 cell) adds harmonics of relative size ~ (0.5/R)(r/R)^4 < 0.4 % at r = 30.
    Tolerance: 1 % on each ratio against B (measured <= 0.1 %)."""
    M, R, c = 96, 40, 48
    i, j = np.meshgrid(np.arange(M), np.arange(M), indexing="ij")
    r = np.hypot(i - c, j - c)
    kind = np.full((M, M), OUTSIDE, np.int8)
    kind[r <= R + 2.5] = HEADSPACE
    kind[r <= R] = BED
    kind[c, c] = INLET
    s = D.solve_pressure(kind, "amg", tol=1e-11)
    Q = 1e-4
    flows = D.face_flows(kind, s.P, Q)
    B = Q / (2 * math.pi * flows.conductance)

    def ring(rb):
        m = (r >= rb - 0.5) & (r < rb + 0.5)
        return s.P[m].mean(), np.log(r[m]).mean()

    ratios = []
    for r1, r2 in [(4, 10), (6, 16), (10, 24), (16, 30)]:
        (p1, l1), (p2, l2) = ring(r1), ring(r2)
        ratios.append((p1 - p2) / (l2 - l1))
    assert ratios == pytest.approx([B] * 4, rel=0.01, abs=0)
    assert max(ratios) / min(ratios) - 1 < 0.01
    assert B == pytest.approx(0.188, rel=0.01, abs=0)     # S / (2 pi) = 1.18 / (2 pi)


@pytest.mark.parametrize("method", ["jacobi", "amg", "direct"])
def test_drum_flows_conserve_mass(ti_cpu, method):
    M = 48 if method == "jacobi" else 96
    kind = D.drum_kind(M)
    assert (kind == INLET).sum() == 1
    assert (kind == BED).sum() / np.isin(kind, (BED, INLET, HEADSPACE)).sum() == pytest.approx(1 / 3, abs=0.03)
    s = D.solve_pressure(kind, method, tol=1e-11)
    Q = 2.5e-5                                       # m^3/s
    f = D.face_flows(kind, s.P, Q)
    imb = D.cell_imbalance(kind, f)
    limit = (1e-12 if method == "direct" else 1e-9) * Q
    assert np.abs(imb).max() <= limit
    assert f.inflow.sum() == pytest.approx(Q, rel=1e-12, abs=0)
    assert f.inflow[kind.ravel() != INLET].max() == 0.0
    assert abs(f.outflow.sum() - Q) <= np.abs(imb).sum() + 1e-13 * Q   # what enters leaves
    assert np.all(f.q >= 0)
    assert np.all(s.P.ravel()[f.a] >= s.P.ravel()[f.b])
    assert np.all(kind.ravel()[f.b[f.outlet_faces]] == HEADSPACE)
    assert set(f.outflow_cells.tolist()) == set(np.flatnonzero(f.outflow > 0).tolist())
    kf = kind.ravel()
    assert not np.any((kf[f.a] == HEADSPACE) & (kf[f.b] == HEADSPACE))
    assert not np.any((kf[f.a] == OUTSIDE) | (kf[f.b] == OUTSIDE))


def test_zero_aeration_gives_zero_flows():
    kind = D.drum_kind(32)
    s = D.solve_pressure(kind, "direct")
    f = D.face_flows(kind, s.P, 0.0)
    assert f.conductance == 0.0 and np.all(f.q == 0.0) and np.all(f.inflow == 0.0)


def test_jacobi_stop_rule_is_honest(ti_cpu):
    """At tol 1e-8 the true max error against the direct solution is <= 10 tol and the estimate
    is >= the true error / 10 (measured: estimate ~ 2 x true error). At an early stop (tol 1e-4)
    the last increment is far below the true error (it understates it by ~1/(1 - rho) ~ 100 on
    M = 48), so a stop on the increment would fail this test."""
    kind = D.drum_kind(48)
    ref = D.solve_pressure(kind, "direct").P
    for tol in (1e-4, 1e-8):
        s = D.solve_pressure(kind, "jacobi", tol=tol)
        true = np.abs(s.P - ref).max()
        assert true <= 10 * tol
        assert s.error_estimate >= true / 10
        assert s.error_estimate <= tol and s.residual <= tol
        assert s.residual == pytest.approx(np.abs(D.bed_residual(kind, s.P)).max(), rel=1e-12, abs=0)
        assert s.last_increment < true / 30
        assert s.work == s.iterations * (kind == BED).sum()
    amg = D.solve_pressure(kind, "amg", tol=1e-8)
    assert np.abs(amg.P - ref).max() <= amg.error_estimate <= 1e-8


def test_jacobi_checkpoints_and_max_iter(ti_cpu):
    kind = D.drum_kind(32)
    ref = D.solve_pressure(kind, "direct").P
    rec, capped = D.jacobi_checkpoints(kind, [1e-2, 1e-4, 1e-6])
    assert capped is None and [r["tol"] for r in rec] == [1e-2, 1e-4, 1e-6]
    its = [r["iterations"] for r in rec]
    assert its == sorted(its) and its[0] < its[-1]
    for r in rec:
        assert np.abs(r["P"] - ref).max() <= 10 * r["tol"]
    with pytest.raises(SSFInputError, match=r"max_iter = 100 .*residual"):
        D.solve_pressure(kind, "jacobi", tol=1e-10, max_iter=100)
    rec, capped = D.jacobi_checkpoints(kind, [1e-2, 1e-10], max_iter=rec[0]["iterations"] + 20)
    assert len(rec) == 1 and "max_iter" in capped
    with pytest.raises(SSFInputError, match="max_iter"):
        D.solve_pressure(kind, "amg", tol=1e-10, max_iter=1)


def test_x0_at_the_solution_converges_at_once(ti_cpu):
    kind = D.drum_kind(24)
    ref = D.solve_pressure(kind, "direct").P
    s = D.solve_pressure(kind, "amg", tol=1e-9, x0=ref)
    assert s.iterations == 0 and np.abs(s.P - ref).max() == 0.0
    j = D.solve_pressure(kind, "jacobi", tol=1e-9, x0=ref)
    assert np.abs(j.P - ref).max() <= 1e-13


def test_order_downhill_is_topological():
    kind = D.drum_kind(64)
    P = D.solve_pressure(kind, "direct", P_inlet=250.0).P
    assert P.max() == 250.0
    order = D.order_downhill(P, kind)
    kf = kind.ravel()
    assert sorted(order.tolist()) == np.flatnonzero(np.isin(kf, (BED, INLET))).tolist()
    assert kf[order[0]] == INLET
    pos = np.full(kind.size, -1)
    pos[order] = np.arange(order.size)
    f = D.face_flows(kind, P, 1e-4)
    to_head = kf[f.b] == HEADSPACE
    assert np.all(pos[f.a[~to_head]] < pos[f.b[~to_head]])
    assert np.all(pos[f.a] >= 0)
    assert np.all(np.diff(P.ravel()[order]) <= 0)


def _kind_ok(M=8):
    k = np.full((M, M), BED, np.int8)
    k[:, -1] = HEADSPACE
    k[2, 2] = INLET
    return k


@pytest.mark.parametrize("kwargs, match", [
    (dict(method="sor"), "method"),
    (dict(tol=0.0), "tol"),
    (dict(tol=1.0), "tol"),
    (dict(tol=-1e-3), "tol"),
    (dict(tol="small"), "tol"),
    (dict(P_inlet=0.0), "P_inlet"),
    (dict(P_inlet=-1.0), "P_inlet"),
    (dict(P_inlet=math.inf), "P_inlet"),
    (dict(P_inlet=math.nan), "P_inlet"),
    (dict(max_iter=0), "max_iter"),
    (dict(max_iter=2.5), "max_iter"),
    (dict(x0=np.zeros((3, 3))), "x0"),
    (dict(x0=np.full((8, 8), np.nan)), "x0"),
    (dict(fixed_values=np.ones((8, 7))), "fixed_values"),
])
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(SSFInputError, match=match):
        D.solve_pressure(_kind_ok(), **kwargs)


def test_bad_kind_is_refused():
    ok = _kind_ok()
    with pytest.raises(SSFInputError, match=r"kind must be a square 2D"):
        D.solve_pressure(ok[:, :6])
    with pytest.raises(SSFInputError, match=r"kind must be a square 2D"):
        D.solve_pressure(ok.ravel())
    with pytest.raises(SSFInputError, match=r"kind must be an integer array.*float64"):
        D.solve_pressure(ok.astype(float))
    with pytest.raises(SSFInputError, match=r"kind must be an integer array.*bool"):
        D.solve_pressure(ok > 0)
    bad = ok.copy()
    bad[4, 5] = 7
    with pytest.raises(SSFInputError, match=r"kind\[4, 5\] = 7.*kind allows only the codes"):
        D.solve_pressure(bad)
    no_inlet = ok.copy()
    no_inlet[2, 2] = BED
    with pytest.raises(SSFInputError, match="kind has no INLET"):
        D.solve_pressure(no_inlet)
    no_head = ok.copy()
    no_head[:, -1] = BED
    with pytest.raises(SSFInputError, match="kind has no HEADSPACE"):
        D.solve_pressure(no_head)
    island = ok.copy()
    island[5:8, 3:6] = OUTSIDE
    island[6, 4] = BED                  # a BED cell walled in by OUTSIDE
    with pytest.raises(SSFInputError, match=r"kind: the connected group of 1 BED cells containing cell \(i, j\) = \(6, 4\)"):
        D.solve_pressure(island, "direct")


def test_bad_flow_input_is_refused():
    kind = D.drum_kind(16)
    P = D.solve_pressure(kind, "direct").P
    for Q in (-1e-5, math.nan, math.inf):
        with pytest.raises(SSFInputError, match="Q_total"):
            D.face_flows(kind, P, Q)
    with pytest.raises(SSFInputError, match="P must be an"):
        D.face_flows(kind, P[:4], 1e-5)
    cut = kind.copy()                    # the INLET cell walled in: no path to the headspace
    ci, cj = np.argwhere(kind == INLET)[0]
    cut[ci - 1:ci + 2, cj - 1:cj + 2] = OUTSIDE
    cut[ci, cj] = INLET
    with pytest.raises(SSFInputError, match="Q_total"):
        D.face_flows(cut, D.solve_pressure(cut, "direct").P, 1e-5)
