"""Contact laws and their time integration against analytic values (SPEC section 1).

Tier 1 of the suite: the pure `@ti.func` laws on scalars, then two-particle and particle-wall
collisions on tiny systems without gravity, compared with the analytic spring-dashpot
restitution e = exp(-eta t_n / 2 m_eff) and contact time t_n = pi / sqrt(k/m_eff - (eta/2m_eff)^2)
(m_eff = m/2 for a wheat pair, m against a wall), for both velocity estimates. Then friction
(Coulomb and viscous branches), the clamped normal law, and the time-step guards.

Measuring a collision: each system holds several independent collisions (pairs far apart, or
grains far apart above one wall) whose initial gap is v0 dt (3 + phase): the contact starts at
the same fraction `phase` of a step for every dt, so the convergence study compares like with
like. The contact time comes from the zero crossings of the overlap, linearly interpolated
between steps; the restitution from the normal relative velocity after separation.

Finding recorded here (not a code bug): the unclamped dashpot force jumps from -eta v_out to 0
when the overlap changes sign, so whether the last in-contact step falls just before or after
the crossing changes the exit speed by about eta dt / m_eff (4.4 % for a pair, 2.3 % at a wall
at the default dt). The realised restitution is therefore first order in dt in the worst phase
for *both* estimates; 'predicted' is second order only away from that phase.
"""

import functools
import math

import numpy as np
import pytest
import taichi as ti

from ssf_taichi.contact import normal_force, spin_velocity, tangential_force, torque
from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import (WHEAT, choose_dt, contact_time, restitution,
                                 time_step_limits)
from ssf_taichi.model import GRAVITY, ModelBuilder
from ssf_taichi.walls import Plane

pytestmark = pytest.mark.usefixtures("ti_cpu")

V0 = 0.1                       # m/s, approach speed (normal relative velocity)
K, ETA, M = WHEAT.k_n, WHEAT.eta_n, WHEAT.mass


def _np(vec):
    """Kernel vector return value -> numpy array."""
    return np.asarray(vec.to_numpy() if hasattr(vec, "to_numpy") else vec, dtype=float)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _perp(u):
    """A unit vector perpendicular to u (2D or 3D)."""
    if len(u) == 2:
        return np.array([-u[1], u[0]])
    return _unit(np.cross(u, [0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.cross(u, [1.0, 0.0, 0.0]))


def _box(x, pad):
    """Explicit grid box around positions x (m): lo, hi padded by `pad` m."""
    x = np.atleast_2d(np.asarray(x, float))
    return x.min(0) - pad, x.max(0) + pad


def _crossings(delta: np.ndarray, dt: float) -> float:
    """Contact duration (s) from overlaps delta[k] at t = (k + 1) dt: interpolated zero crossings."""
    pos = np.flatnonzero(delta > 0)
    assert len(pos) > 5, "no contact happened"
    a, b = pos[0], pos[-1]
    assert a > 0 and b + 1 < len(delta), "contact not fully resolved in the recorded window"
    assert np.all(delta[a:b + 1] > 0), "contact broke off and restarted"
    t_in = (a + 1) * dt - dt * delta[a] / (delta[a] - delta[a - 1])
    t_out = (b + 1) * dt + dt * delta[b] / (delta[b] - delta[b + 1])
    return t_out - t_in


def _step_and_record(sim, n_steps, overlap_fn):
    out = []
    for _ in range(n_steps):
        sim.advance(1, check=False)
        out.append(overlap_fn(sim.x.to_numpy()))
    return np.array(out)


N_PHASES = 8
PHASES = tuple((k + 0.5) / N_PHASES for k in range(N_PHASES))  # contact start, fraction of a step
UNEQUAL = (M, 3 * M)           # masses of the extra unequal pairs: m_eff = 3 M / 4


@functools.lru_cache(maxsize=None)
def collisions(dim, estimate, dt_scale, clamp=False):
    """One Simulation (no gravity) holding, far apart from each other,
      - len(PHASES) equal-mass head-on pairs along an oblique direction u,
      - 2 pairs of masses UNEQUAL (phases 0.2, 0.4),
      - len(PHASES) grains flying at V0 into a Plane of oblique normal n,
    at dt = dt_scale x the default dt. Returns numpy results only (no field outlives the call):
    dict(dt, e_pair, tn_pair, e_uneq, tn_uneq, e_wall, tn_wall), one entry per collision."""
    from ssf_taichi.engine import Simulation
    mat = WHEAT.with_(velocity_estimate=estimate, clamp_normal=clamp)
    dt = time_step_limits(mat)["dt_default"] * dt_scale
    d, r = mat.d_p, mat.radius
    u = _unit([0.6, 0.8] if dim == 2 else [1, 1, 1])     # pair approach direction
    n = _unit([0.0, 1.0] if dim == 2 else [1, 2, 2])     # wall normal
    p = _perp(n)
    x, v, m = [], [], []
    pair_phases = [(ph, M, M) for ph in PHASES] + [(0.2, *UNEQUAL), (0.4, *UNEQUAL)]
    for k, (ph, mi, mj) in enumerate(pair_phases):
        g = V0 * dt * (3 + ph)
        c = 12 * d * n + 4 * d * k * p
        x += [c - (0.5 * d + 0.5 * g) * u, c + (0.5 * d + 0.5 * g) * u]
        v += [mj / (mi + mj) * V0 * u, -mi / (mi + mj) * V0 * u]   # zero total momentum
        m += [mi, mj]
    n_pair = 2 * len(pair_phases)
    for k, ph in enumerate(PHASES):
        x.append(4 * d * k * p + (r + V0 * dt * (3 + ph)) * n)
        v.append(-V0 * n)
        m.append(M)
    x, v = np.array(x), np.array(v)
    b = ModelBuilder(dim, mat, gravity=0.0)
    b.add_grains(x, v=v, mass=np.array(m))
    b.add_wall(Plane((0.0,) * dim, n, name="floor"))
    sim = Simulation(b.finalize(*_box(x, 2 * d)), dt=dt)
    n_steps = int(1.2 * contact_time(K, ETA, M) / dt) + 8   # the wall contact is the longest

    def overlaps(xa):
        pairs = d - np.linalg.norm(xa[0:n_pair:2] - xa[1:n_pair:2], axis=1)
        return np.concatenate([pairs, r - xa[n_pair:] @ n])

    delta = _step_and_record(sim, n_steps, overlaps)
    va = sim.v.to_numpy()
    e_pairs = -((va[0:n_pair:2] - va[1:n_pair:2]) @ u) / V0
    tn = np.array([_crossings(delta[:, k], sim.dt) for k in range(delta.shape[1])])
    npp = len(PHASES)
    return dict(dt=sim.dt, e_pair=e_pairs[:npp], tn_pair=tn[:npp], e_uneq=e_pairs[npp:],
                tn_uneq=tn[npp:n_pair // 2], e_wall=(va[n_pair:] @ n) / V0, tn_wall=tn[n_pair // 2:])


def errors(dim, estimate, kind, dt_scale, clamp=False):
    """Relative errors (e, t_n) of collision `kind` ('pair' or 'wall') against the analytic law."""
    res = collisions(dim, estimate, dt_scale, clamp)
    m_eff = M / 2 if kind == "pair" else M
    return (res["e_" + kind] / restitution(K, ETA, m_eff) - 1,
            res["tn_" + kind] / contact_time(K, ETA, m_eff) - 1)


# ------------------------------------------------------------------ pure laws (no fields)

@ti.kernel
def _normal_both(delta: ti.f64, vn: ti.f64, k: ti.f64, eta: ti.f64) -> ti.types.vector(2, ti.f64):
    return ti.Vector([normal_force(delta, vn, k, eta, False), normal_force(delta, vn, k, eta, True)])


@ti.kernel
def _tangential3(vt: ti.types.vector(3, ti.f64), fn: ti.f64, mu: ti.f64,
                 gamma: ti.f64) -> ti.types.vector(4, ti.f64):
    f, visc = tangential_force(vt, fn, mu, gamma)
    return ti.Vector([f[0], f[1], f[2], ti.cast(visc, ti.f64)])


@ti.kernel
def _tangential2(vt: ti.types.vector(2, ti.f64), fn: ti.f64, mu: ti.f64,
                 gamma: ti.f64) -> ti.types.vector(3, ti.f64):
    f, visc = tangential_force(vt, fn, mu, gamma)
    return ti.Vector([f[0], f[1], ti.cast(visc, ti.f64)])


@ti.kernel
def _spin_torque2(w: ti.f64, r: ti.types.vector(2, ti.f64),
                  f: ti.types.vector(2, ti.f64)) -> ti.types.vector(3, ti.f64):
    sv = spin_velocity(ti.Vector([w]), r)
    tq = torque(r, f)
    return ti.Vector([sv[0], sv[1], tq[0]])


@ti.kernel
def _spin_torque3(w: ti.types.vector(3, ti.f64), r: ti.types.vector(3, ti.f64),
                  f: ti.types.vector(3, ti.f64)) -> ti.types.vector(6, ti.f64):
    sv = spin_velocity(w, r)
    tq = torque(r, f)
    return ti.Vector([sv[0], sv[1], sv[2], tq[0], tq[1], tq[2]])


def test_normal_force_law_values_and_clamp():
    # compression, approaching: spring + dashpot both repulsive
    f, fc = _np(_normal_both(1e-4, -0.1, K, ETA))
    assert f == pytest.approx(K * 1e-4 + ETA * 0.1, rel=1e-14)
    assert fc == pytest.approx(f, rel=1e-14)
    # separating fast at small overlap: the unclamped law pulls (negative), the clamped one is 0
    f, fc = _np(_normal_both(1e-6, 0.1, K, ETA))
    assert f == pytest.approx(K * 1e-6 - ETA * 0.1, rel=1e-14) and f < 0
    assert fc == 0.0
    # separating slowly: both equal and positive
    f, fc = _np(_normal_both(1e-4, 0.01, K, ETA))
    assert f == pytest.approx(K * 1e-4 - ETA * 0.01, rel=1e-14) and f > 0 and fc == f


def test_tangential_force_branch_selection_3d():
    vt = np.array([3e-4, -4e-4, 0.0])            # |vt| = 5e-4 m/s
    fn, mu, gamma = 1e-3, 0.5, 1.0                # Coulomb cap 5e-4 N
    # viscous branch: gamma |vt| = 5e-4 * 0.5 < mu fn
    out = _np(_tangential3(vt, fn, mu, 0.5))
    assert out[3] == 1.0
    np.testing.assert_allclose(out[:3], -0.5 * vt, rtol=1e-13)
    # Coulomb branch: gamma |vt| = 5e-4 > mu fn = 2.5e-4 (mu = 0.25): magnitude mu |fn|, along -vt
    out = _np(_tangential3(vt, fn, 0.25, gamma))
    assert out[3] == 0.0
    np.testing.assert_allclose(out[:3], -0.25 * fn * vt / np.linalg.norm(vt), rtol=1e-13)
    # |F_n| is used: a (tensile) negative normal force caps at mu |F_n| too
    out = _np(_tangential3(vt, -fn, 0.25, gamma))
    np.testing.assert_allclose(np.linalg.norm(out[:3]), 0.25 * fn, rtol=1e-13)
    # no tangential velocity: no force, not counted as viscous
    out = _np(_tangential3(np.zeros(3), fn, mu, gamma))
    assert np.all(out == 0.0)


def test_tangential_force_2d_is_antiparallel_and_capped():
    vt = np.array([-2e-3, 1e-3])
    for gamma in (1e-3, 1.0, 100.0):
        f = _np(_tangential2(vt, 2e-3, 0.5, gamma))
        mag = min(gamma * np.linalg.norm(vt), 0.5 * 2e-3)
        np.testing.assert_allclose(f[:2], -mag * vt / np.linalg.norm(vt), rtol=1e-13)
        assert f[2] == (1.0 if gamma * np.linalg.norm(vt) <= 0.5 * 2e-3 else 0.0)


def test_spin_velocity_and_torque_conventions():
    # 2D: w > 0 counter-clockwise in (x, z): point at +x moves +z; torque = r0 f1 - r1 f0
    out = _np(_spin_torque2(2.0, np.array([0.1, 0.0]), np.array([0.0, 3.0])))
    np.testing.assert_allclose(out, [0.0, 0.2, 0.3], atol=1e-15)
    w, r, f = np.array([0.3, -1.0, 2.0]), np.array([0.1, 0.2, -0.05]), np.array([1.0, 0.5, -2.0])
    out = _np(_spin_torque3(w, r, f))
    np.testing.assert_allclose(out[:3], np.cross(w, r), rtol=1e-13)
    np.testing.assert_allclose(out[3:], np.cross(r, f), rtol=1e-13)


# ------------------------------------------------------------------ pair and wall collisions

def test_analytic_reference_values():
    """SPEC numbers: wheat pair e ~ 0.10, t_n ~ 2.1e-3 s; wall e ~ 0.24, t_n ~ 2.6e-3 s."""
    lim = time_step_limits(WHEAT)
    assert lim["e_pair"] == pytest.approx(0.1014, abs=2e-4)
    assert lim["t_n_pair"] == pytest.approx(2.086e-3, rel=1e-3)
    assert 0.23 < lim["e_wall"] < 0.25 and 2.5e-3 < lim["t_n_wall"] < 2.7e-3
    assert lim["e_wall"] == restitution(K, ETA, M) and lim["t_n_wall"] == contact_time(K, ETA, M)
    assert lim["dt_default"] == pytest.approx(lim["t_n_pair"] / 100, rel=1e-12)


def _jump(kind, dt_scale):
    """Relative exit-speed change from one step of the end-of-contact dashpot pull:
    eta dt / m_eff (the O(dt) bound on the phase-dependent restitution error)."""
    m_eff = M / 2 if kind == "pair" else M
    return ETA * time_step_limits(WHEAT)["dt_default"] * dt_scale / m_eff


@pytest.mark.parametrize("kind", ["pair", "wall"])
@pytest.mark.parametrize("dim", [2, 3])
def test_collision_lagged_first_order(dim, kind):
    """'lagged' (thesis leap-frog), every phase: e is low, by at most 1.6 x eta dt/m_eff (< 8 %
    pair, < 4 % wall at the default dt), at dt and at dt/4 (an O(dt) bound); t_n is short by
    < 1 %. At dt/4 the phase-mean e error and the t_n error drop by 2.5..6x (first order: 4)."""
    e1, t1 = errors(dim, "lagged", kind, 1.0)
    e4, t4 = errors(dim, "lagged", kind, 0.25)
    assert np.all(e1 < 0) and np.all(e4 < 0), (e1, e4)
    assert np.all(-e1 < 1.6 * _jump(kind, 1.0)), e1
    assert np.all(-e4 < 1.6 * _jump(kind, 0.25)), e4
    assert np.all(-e1 < (0.08 if kind == "pair" else 0.04)), e1
    assert np.all(np.abs(t1) < 0.01), t1
    ratio_mean = np.mean(np.abs(e1)) / np.mean(np.abs(e4))
    assert 2.5 < ratio_mean < 6, (e1, e4)
    ratio_t = t1 / t4
    assert np.all((ratio_t > 2.5) & (ratio_t < 6)), ratio_t


@pytest.mark.parametrize("kind", ["pair", "wall"])
@pytest.mark.parametrize("dim", [2, 3])
def test_collision_predicted(dim, kind):
    """'predicted', every phase: |e error| <= 1.1 x eta dt/m_eff (< 5 % pair, < 2.5 % wall at the
    default dt) at dt and at dt/4; the phase-mean error drops by > 2.5x at dt/4. t_n error
    < 0.2 % and second order (> 8x smaller at dt/4). Pairs (t_n/dt = 100): away from the
    end-of-contact jump the e error is second order, so the median over phases is < 0.1 %."""
    e1, t1 = errors(dim, "predicted", kind, 1.0)
    e4, t4 = errors(dim, "predicted", kind, 0.25)
    assert np.all(np.abs(e1) < 1.1 * _jump(kind, 1.0)), e1
    assert np.all(np.abs(e4) < 1.1 * _jump(kind, 0.25)), e4
    assert np.all(np.abs(e1) < (0.05 if kind == "pair" else 0.025)), e1
    assert np.mean(np.abs(e1)) / np.mean(np.abs(e4)) > 2.5, (e1, e4)
    assert np.all(np.abs(t1) < 2e-3), t1
    assert np.all(np.abs(t4) < np.abs(t1) / 8), (t1, t4)
    if kind == "pair":
        assert np.median(np.abs(e1)) < 1e-3, e1


def test_pair_unequal_masses_uses_reduced_mass():
    """Masses m and 3m: m_eff = 3m/4 (2D, 'predicted', default dt): e within 5 %, t_n within
    0.5 % of the analytic values, which differ clearly from the equal-mass pair's."""
    res = collisions(2, "predicted", 1.0)
    m_eff = UNEQUAL[0] * UNEQUAL[1] / sum(UNEQUAL)
    np.testing.assert_allclose(res["e_uneq"], restitution(K, ETA, m_eff), rtol=0.05)
    np.testing.assert_allclose(res["tn_uneq"], contact_time(K, ETA, m_eff), rtol=5e-3)
    assert restitution(K, ETA, m_eff) > 1.5 * restitution(K, ETA, M / 2)


# ------------------------------------------------------------------ clamped normal law

def _clamped_reference(m_eff):
    """Restitution of the clamped law: the grains leave when k delta + eta d(delta)/dt = 0."""
    from scipy.integrate import solve_ivp

    def rhs(_t, y):
        return [y[1], -max(K * y[0] + ETA * y[1], 0.0) / m_eff]

    def zero_force(_t, y):
        return K * y[0] + ETA * y[1]
    zero_force.terminal, zero_force.direction = True, -1
    sol = solve_ivp(rhs, (0, 0.02), [0.0, 1.0], events=zero_force, rtol=1e-11, atol=1e-14,
                    max_step=1e-6)
    return -sol.y_events[0][0][1]


def test_clamped_normal_force_restitution():
    """Clamped (2D, default dt, 'predicted'): e about 0.25 (pair) and 0.35 (wall), above the
    unclamped 0.10 / 0.24; within 3 % of an ODE reference of the clamped law, every phase."""
    res = collisions(2, "predicted", 1.0, clamp=True)
    e_pair, e_wall = res["e_pair"], res["e_wall"]
    ref_pair, ref_wall = _clamped_reference(M / 2), _clamped_reference(M)
    assert 0.22 < ref_pair < 0.28 and 0.32 < ref_wall < 0.38
    assert np.all((e_pair > 0.2) & (e_pair < 0.3)), e_pair
    assert np.all((e_wall > 0.3) & (e_wall < 0.4)), e_wall
    assert np.all(e_pair > restitution(K, ETA, M / 2) + 0.1)
    assert np.all(e_wall > restitution(K, ETA, M) + 0.08)
    np.testing.assert_allclose(e_pair, ref_pair, rtol=0.03)
    np.testing.assert_allclose(e_wall, ref_wall, rtol=0.03)


# ------------------------------------------------------------------ friction on a floor

def _grains_on_floor(dim, mat, v_t, dt=None, mass=None, unsafe=False):
    """Grains (masses `mass`, kg, default the material's) resting on a floor (z = 0) at the
    equilibrium overlap m g / k, 4 d apart, with horizontal velocities v_t (shape (N, dim - 1)),
    gravity on; `unsafe` lets dt exceed the accepted limit."""
    from ssf_taichi.engine import Simulation
    v_t = np.atleast_2d(np.asarray(v_t, float))
    m = np.full(len(v_t), mat.mass) if mass is None else np.asarray(mass, float)
    deq = m * GRAVITY / mat.k_n
    x = np.zeros((len(v_t), dim))
    x[:, 0] = 4 * mat.d_p * np.arange(len(v_t))
    x[:, -1] = mat.radius - deq
    v = np.zeros((len(v_t), dim))
    v[:, :-1] = v_t
    b = ModelBuilder(dim, mat)
    b.add_grains(x, v=v, mass=m)
    normal = np.zeros(dim)
    normal[-1] = 1.0
    b.add_wall(Plane((0.0,) * dim, normal, name="floor"))
    lo = -0.05 * np.ones(dim)
    lo[-1] = -0.01
    return Simulation(b.finalize(lo, 0.05 * np.ones(dim)), dt=dt, unsafe=unsafe)


MU_SLIDE, V_FAST, V_SLOW = 0.5, 0.05, 1e-5   # -, m/s, m/s
FRACS = (0.25, 0.5, 0.75)                     # sampling times, fractions of the stopping time


@functools.lru_cache(maxsize=None)
def floor_run(estimate, integrator="auto"):
    """2D, gravity on, mu_pw = 0.5: a fast grain (V_FAST, Coulomb branch: gamma v >> mu m g) and a
    slow one (V_SLOW, viscous branch) sliding on a floor, far apart. Returns numpy records."""
    mat = WHEAT.with_(mu_pw=MU_SLIDE, velocity_estimate=estimate, tangential_integrator=integrator)
    assert mat.gamma_pw * V_SLOW < MU_SLIDE * M * GRAVITY < mat.gamma_pw * V_FAST
    sim = _grains_on_floor(2, mat, [[V_FAST], [V_SLOW]])
    out = dict(dt=sim.dt, diag0=sim.check())
    sim.advance(1, check=False)
    out["v1"] = sim.v.to_numpy()[:2, 0].copy()
    t_stop = V_FAST / (MU_SLIDE * GRAVITY)
    out["samples"] = []
    for frac in FRACS:
        sim.advance(int(round(frac * t_stop / sim.dt)) - sim.step_count, check=False)
        out["samples"].append((sim.t, sim.v.to_numpy()[:2].copy(), sim.check()))
    sim.advance(int(0.5 * t_stop / sim.dt) + 100, check=False)
    out["v_end"] = sim.v.to_numpy()[:2].copy()
    return out


@pytest.mark.parametrize("estimate", ["lagged", "predicted"])
def test_sliding_grain_coulomb_deceleration(estimate):
    """gamma |v| >> mu F_n: Coulomb branch, v(t) = v0 - mu_pw g t within 0.2 % of v0 (v sampled
    at t - dt/2, leap-frog), no vertical motion (< 1e-6 v0); at rest (< 1e-6 m/s) after the
    stopping time v0 / (mu g)."""
    res = floor_run(estimate)
    a = MU_SLIDE * GRAVITY
    for t, v, diag in res["samples"]:
        assert v[0, 0] == pytest.approx(V_FAST - a * (t - 0.5 * res["dt"]), abs=2e-3 * V_FAST)
        assert abs(v[0, 1]) < 1e-6 * V_FAST
        assert diag["tangential_contacts"] - diag["viscous_contacts"] >= 1   # a Coulomb contact
    assert res["samples"][-1][1][0, 0] < 0.5 * V_FAST
    assert np.abs(res["v_end"][0]).max() < 1e-6


@pytest.mark.parametrize("estimate", ["lagged", "predicted"])
def test_slow_grain_viscous_branch(estimate):
    """|v| = 1e-5 m/s: gamma |v| < mu F_n, viscous branch (the diagnostics count one viscous and
    one Coulomb contact); the first step removes exactly gamma_pw v0 dt / m (explicit force
    gamma v, rel. 1e-9), the fast grain loses mu g dt; then the slip decays below 1e-3 v0."""
    res = floor_run(estimate)
    assert res["diag0"]["tangential_contacts"] == 2 and res["diag0"]["viscous_contacts"] == 1
    dt, g_pw = res["dt"], WHEAT.gamma_pw
    assert res["v1"][1] == pytest.approx(V_SLOW * (1 - g_pw * dt / M), rel=1e-9)
    assert res["v1"][0] == pytest.approx(V_FAST - MU_SLIDE * GRAVITY * dt, rel=1e-9)
    assert abs(res["samples"][0][1][1, 0]) < 1e-3 * V_SLOW


def test_slow_grain_viscous_branch_exponential():
    """Exponential friction: over one step the slow grain's slip decays by the viscous
    coefficient gamma_eff = gamma (1 - e^-x) / x, x = B gamma dt / m (wall contact, no spin:
    bed factor B = 2; docs/model.md section 1.4), derived here from the formula, not the code;
    the Coulomb branch (fast grain) is unchanged: it loses exactly mu g dt."""
    res = floor_run("lagged", "exponential")
    dt, g_pw = res["dt"], WHEAT.gamma_pw
    x = 2.0 * g_pw * dt / M
    g_eff = g_pw * (1 - math.exp(-x)) / x
    assert g_eff < 0.9 * g_pw                                  # a real difference at this dt
    assert res["v1"][1] == pytest.approx(V_SLOW * (1 - g_eff * dt / M), rel=1e-9)
    assert res["v1"][0] == pytest.approx(V_FAST - MU_SLIDE * GRAVITY * dt, rel=1e-9)


# ------------------------------------------------------------------ time-step guards

def test_user_dt_above_limit_is_refused_with_range():
    lim = time_step_limits(WHEAT)
    with pytest.raises(SSFInputError) as ei:
        choose_dt(WHEAT, 2 * lim["dt_limit"])
    msg = str(ei.value)
    assert "dt" in msg and "Allowed range" in msg and f"{lim['dt_limit']:.4g}" in msg
    for bad in (0.0, -1e-5):
        with pytest.raises(SSFInputError, match="dt must be > 0"):
            choose_dt(WHEAT, bad)
    # accepted: at the limit, and above it with unsafe
    assert choose_dt(WHEAT, lim["dt_limit"])[0] == lim["dt_limit"]
    assert choose_dt(WHEAT, 2 * lim["dt_limit"], unsafe=True)[0] == 2 * lim["dt_limit"]
    assert choose_dt(WHEAT, None)[0] == lim["dt_default"]


def test_simulation_refuses_unsafe_dt():
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT)
    b.add_grains([[0.0, 0.0]])
    model = b.finalize((-0.05, -0.05), (0.05, 0.05))
    with pytest.raises(SSFInputError, match="dt = "):
        Simulation(model, dt=1e-3)


def test_default_dt_respects_contact_and_tangential_limits():
    """Explicit friction: default dt <= t_n/100 and (lagged) lambda dt <= 1 for every contact
    kind, with lambda computed here from first principles: gamma (sum 1/m + sum R^2/I).
    Exponential friction (the default with rotation): no tangential limit, so dt = t_n/100 with
    and without spin; the accepted limit is t_n/10."""
    for mat in (WHEAT, WHEAT.with_(rotation=True), WHEAT.with_(tangential_integrator="exponential")):
        lim = time_step_limits(mat)
        t_n = min(lim["t_n_pair"], lim["t_n_wall"])
        assert lim["dt_default"] == pytest.approx(t_n / 100, rel=1e-12)
    lim = time_step_limits(WHEAT.with_(rotation=True))
    assert lim["dt_limit"] == pytest.approx(min(lim["t_n_pair"], lim["t_n_wall"]) / 10, rel=1e-12)
    for rotation in (False, True):
        mat = WHEAT.with_(rotation=rotation, tangential_integrator="explicit")
        lim = time_step_limits(mat)
        dt = lim["dt_default"]
        spin = 2.5 / M if rotation else 0.0     # R^2 / I = 1 / (0.4 m)
        lam_pair = mat.gamma_pp * 2 * (1 / M + spin)
        lam_wall = mat.gamma_pw * (1 / M + spin)
        assert dt <= min(lim["t_n_pair"], lim["t_n_wall"]) / 100 * (1 + 1e-12)
        assert lam_pair * dt <= 1 + 1e-12 and lam_wall * dt <= 1 + 1e-12
        assert lim["dt_limit"] * max(lam_pair, lam_wall) <= 2 + 1e-12
    explicit = WHEAT.with_(tangential_integrator="explicit")
    assert (time_step_limits(explicit.with_(rotation=True))["dt_default"]
            < time_step_limits(explicit)["dt_default"] / 2)


def _slip_history(mat, masses, dt, steps):
    """Contact-point slip u / u0, shape (steps, N), of grains of `masses` (kg) that start sliding
    slowly (u0 = 1e-5 m/s: viscous branch) on a floor, 2D, at step dt (s; --unsafe, so dt may
    exceed the accepted limit on purpose)."""
    u0 = 1e-5
    sim = _grains_on_floor(2, mat, [[u0]] * len(masses), dt=dt, mass=masses, unsafe=True)
    out = []
    for _ in range(steps):
        sim.advance(1, check=False)
        st = sim.state()
        u = st["v"][:, 0].copy()
        if mat.rotation:
            u += st["w"] * st["radius"]   # contact-point velocity v + w x (-r n), n = +z
        out.append(u / u0)
    return np.array(out)


ESTIMATES = ("lagged", "predicted", "predicted_all")
#: explicit stability limit of h = lambda dt for one contact (derived in the test below)
H_LIMIT = {"lagged": 2.0, "predicted": 2.0, "predicted_all": 1.0}
STABLE, UNSTABLE = 0.9, 1.15          # h / H_LIMIT of the two grains


@pytest.mark.parametrize("rotation", [False, True])
@pytest.mark.parametrize("estimate", ESTIMATES)
def test_explicit_viscous_friction_stability_limit(estimate, rotation):
    """Explicit viscous friction (Eq. 2.4 evaluated forward), one grain sliding slowly on a
    floor. Slip u of the contact point, h = lambda dt, lambda = gamma_pw (1/m + r^2/I) with
    r^2/I = 2.5/m when spins are integrated (derived here, not read from material.py):
      'lagged', 'predicted' (the friction law sees v(t - dt/2)): u' = (1 - h) u, stable iff h < 2;
      'predicted_all' (it sees u* = u + a dt/2): u' = u - h u*, u*' = u' - h u* / 2, with the
      characteristic polynomial z^2 - (1 - 1.5 h) z - 0.5 h and its root z = -1 at h = 1:
      stable iff h < 1.
    One run holds two grains whose masses put them at h = 0.9 and 1.15 x that limit: the first
    slip decays below 1e-3 of its start in 200 steps; the second grows at least 10-fold until
    the Coulomb cap holds it and then chatters (its sign flips on most steps). The largest step
    accepted without --unsafe keeps h below the limit; the run's step is refused."""
    mat = WHEAT.with_(rotation=rotation, velocity_estimate=estimate,
                      tangential_integrator="explicit")
    spin = 2.5 if rotation else 0.0
    lam = lambda m: mat.gamma_pw * (1.0 + spin) / m   # noqa: E731
    h_lim = H_LIMIT[estimate]
    dt = STABLE * h_lim / lam(M)
    masses = [M, M * STABLE / UNSTABLE]              # lam(masses[1]) dt = UNSTABLE h_lim
    assert lam(M) * time_step_limits(mat)["dt_limit"] <= h_lim * (1 + 1e-12)
    with pytest.raises(SSFInputError, match="above the stability limit"):
        choose_dt(mat, dt)
    u = _slip_history(mat, masses, dt, 200)
    assert abs(u[-1, 0]) < 1e-3, u[-5:, 0]
    assert np.abs(u[:, 1]).max() > 10, u[:20, 1]
    tail = np.sign(u[-60:, 1])
    assert np.count_nonzero(tail[1:] != tail[:-1]) >= 0.8 * (len(tail) - 1), u[-10:, 1]


def test_exponential_friction_stable_beyond_explicit_limit():
    """The default exponential integration of the viscous branch (gamma_eff = gamma (1 - e^-x)/x
    over the step) at the unstable explicit step and beyond (h = 2.3 and 6, with spins): the
    slip decays below 1e-3 of its start in 200 steps without ever changing sign (an exact
    exponential decay does not overshoot)."""
    mat = WHEAT.with_(rotation=True, tangential_integrator="exponential")
    lam = mat.gamma_pw * 3.5 / M
    dt = 2.3 / lam
    u = _slip_history(mat, [M, M * 2.3 / 6.0], dt, 200)
    assert np.all(np.abs(u[-1]) < 1e-3), u[-1]
    assert np.all(u > 0), u.min(axis=0)


# ------------------------------------------------------------------ initial-state refusal

def test_overlapping_initial_grains_are_refused():
    d = WHEAT.d_p
    b = ModelBuilder(3, WHEAT)
    x = [[0.0, 0.0, 0.0], [5 * d, 0.0, 0.0], [5.5 * d, 0.0, 0.0]]
    b.add_grains(x)
    with pytest.raises(SSFInputError, match=r"particles 1 and 2") as ei:
        b.finalize(*_box(x, 2 * d))
    assert "overlap" in str(ei.value)
    # a settled-bed overlap (5 % of the contact distance) is accepted
    b = ModelBuilder(3, WHEAT)
    x = [[0.0, 0.0, 0.0], [0.95 * d, 0.0, 0.0]]
    b.add_grains(x)
    assert b.finalize(*_box(x, 2 * d)).n_grains == 2


# ------------------------------------------------------------------ friction cap while a contact pulls

def _impulse_reference(m_eff):
    """Normal impulses of one unclamped spring-dashpot contact at approach speed V0: the exact
    overlap delta(t) = V0/w exp(-b t) sin(w t) (b = eta / 2 m_eff) until it returns to zero,
    force F = k delta + eta d(delta)/dt. Returns (int F dt, int |F| dt, int max(F, 0) dt) in N s."""
    b = ETA / (2 * m_eff)
    w = math.sqrt(K / m_eff - b * b)
    t = np.linspace(0.0, math.pi / w, 400001)
    e = np.exp(-b * t)
    delta = V0 / w * e * np.sin(w * t)
    ddelta = V0 / w * e * (w * np.cos(w * t) - b * np.sin(w * t))
    f = K * delta + ETA * ddelta
    return (np.trapezoid(f, t), np.trapezoid(np.abs(f), t), np.trapezoid(np.maximum(f, 0.0), t))


@functools.lru_cache(maxsize=None)
def sliding_impacts(cap):
    """2D, no gravity, dt = default / 10: a grain sliding at V_T along a floor hits it at V0, and
    a pair meets head-on at V0 while sliding past each other at +-V_T_PAIR; gamma |v_t| >> mu |F_n|
    (Coulomb branch throughout). Returns the tangential impulse per unit mass (m/s) that friction
    took from the wall grain and from one pair grain: for the pair, the velocity change of each
    step projected on that step's contact tangent (the pair slides ~ 3 % of d past each other, so
    the normal turns by about 2 degrees during the contact)."""
    from ssf_taichi.engine import Simulation
    mat = WHEAT.with_(friction_cap=cap)
    dt = time_step_limits(mat)["dt_default"] / 10
    d, r = mat.d_p, mat.radius
    gap = V0 * dt * 3.3
    # the pair, offset so that it is aligned at mid-contact (mean slip ~ 2 V_T_PAIR - 0.035 m/s):
    # the overlap lost to sliding past each other stays < 1 % of the peak overlap
    off = 2 * V_T_PAIR * gap / V0 + (2 * V_T_PAIR - 0.035) * contact_time(K, ETA, M / 2) / 2
    x = np.array([[0.0, r + gap], [10 * d, 5 * d], [10 * d + d + gap, 5 * d + off]])
    v = np.array([[V_T, -V0], [0.5 * V0, V_T_PAIR], [-0.5 * V0, -V_T_PAIR]])
    b = ModelBuilder(2, mat, gravity=0.0)
    b.add_grains(x, v=v)
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
    sim = Simulation(b.finalize(np.array([-0.02, -0.01]), np.array([0.1, 0.05])), dt=dt)
    loss_pair = 0.0
    v_old = sim.v.to_numpy()
    for _ in range(int(1.3 * contact_time(K, ETA, M) / dt) + 10):
        xa = sim.x.to_numpy()
        sim.advance(1, check=False)
        va = sim.v.to_numpy()
        n = (xa[1] - xa[2]) / np.linalg.norm(xa[1] - xa[2])
        loss_pair += (va[1] - v_old[1]) @ np.array([-n[1], n[0]])
        v_old = va
    assert va[0, 1] > 0 and va[1, 0] < 0          # both collisions are over (rebound)
    return dict(wall=V_T - va[0, 0], pair=loss_pair)


V_T = 1.0         # m/s, wall sliding speed: gamma_pw V_T = 3 N >> mu_pw |F_n| (< 0.03 N)
V_T_PAIR = 0.06   # m/s, each pair grain: the relative slip falls from 0.12 to ~ 0.05 m/s, and
                  # gamma_pp 0.05 m/s > mu_pp |F_n| (< 0.008 N): Coulomb branch throughout


@pytest.mark.parametrize("cap", ["abs", "compressive"])
def test_sliding_impact_friction_cap(cap):
    """A sliding impact loses mu / m times the friction-capped normal impulse of tangential
    speed: int |F_n| dt with the thesis' cap mu |F_n| ('abs'), int max(F_n, 0) dt with
    'compressive' (within 1.5 %, from the exact overlap of the linear contact). Against the
    textbook mu (1 + e) v_n (that is mu int F_n dt / m), 'abs' loses about 18 % (wall) and 28 %
    (pair) more, 'compressive' half of that excess (docs/model.md section 1.3)."""
    res = sliding_impacts(cap)
    for kind, m_eff, mu in (("wall", M, WHEAT.mu_pw), ("pair", M / 2, WHEAT.mu_pp)):
        i_net, i_abs, i_pos = _impulse_reference(m_eff)
        assert i_net == pytest.approx(m_eff * V0 * (1 + restitution(K, ETA, m_eff)), rel=1e-6)
        ref = mu * (i_abs if cap == "abs" else i_pos) / M
        assert res[kind] == pytest.approx(ref, rel=0.015), (kind, res[kind], ref)
        excess = res[kind] / (mu * i_net / M) - 1
        if cap == "abs":
            assert excess == pytest.approx({"wall": 0.18, "pair": 0.28}[kind], abs=0.03)
        else:
            assert excess == pytest.approx(0.5 * (i_abs / i_net - 1), rel=0.1)


def test_friction_cap_is_checked():
    with pytest.raises(SSFInputError, match="friction_cap"):
        WHEAT.with_(friction_cap="positive")


# ------------------------------------------------------------------ friction on geometry particles

def _first_step_on(surface, geometry_friction, v_t, wall_mu=None):
    """2D, gravity on: one grain resting (overlap m g / k) on top of a large static geometry
    particle (surface='geometry') or on an analytic floor ('wall', with its own Coulomb
    coefficient `wall_mu` unless None), sliding at v_t; returns the change of its horizontal
    velocity over the first step and dt."""
    from ssf_taichi.engine import Simulation
    mat = WHEAT.with_(geometry_friction=geometry_friction, velocity_estimate="lagged")
    rg = 0.02
    deq = mat.mass * GRAVITY / mat.k_n
    b = ModelBuilder(2, mat)
    if surface == "geometry":
        b.add_grains([[0.0, rg + mat.radius - deq]], v=[[v_t, 0.0]])
        b.add_geometry([[0.0, 0.0]], radius=rg)
    else:
        b.add_grains([[0.0, mat.radius - deq]], v=[[v_t, 0.0]])
        b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor", mu=wall_mu))
    sim = Simulation(b.finalize(np.array([-0.05, -0.03]), np.array([0.05, 0.06])))
    sim.advance(1, check=False)
    return sim.v.to_numpy()[0, 0] - v_t, sim.dt


@pytest.mark.parametrize("v_t", [0.05, 1e-5])    # Coulomb branch, viscous branch
def test_geometry_friction_choice(v_t):
    """Material.geometry_friction='grain' gives a grain on a geometry particle the grain-grain
    friction: in the Coulomb branch it loses mu g dt of speed (mu_pp 0.5 instead of mu_pw 1.5),
    in the viscous branch gamma v dt / m (gamma_pp 1 instead of gamma_pw 3); analytic walls keep
    the wall values whatever the option."""
    dv_wall, dt = _first_step_on("geometry", "wall", v_t)
    dv_grain, _ = _first_step_on("geometry", "grain", v_t)
    if v_t > 1e-3:
        assert dv_wall == pytest.approx(-WHEAT.mu_pw * GRAVITY * dt, rel=1e-6)
        assert dv_grain == pytest.approx(-WHEAT.mu_pp * GRAVITY * dt, rel=1e-6)
    else:
        assert dv_wall == pytest.approx(-WHEAT.gamma_pw * v_t * dt / M, rel=1e-6)
        assert dv_grain == pytest.approx(-WHEAT.gamma_pp * v_t * dt / M, rel=1e-6)
    assert _first_step_on("wall", "grain", v_t)[0] == _first_step_on("wall", "wall", v_t)[0]
    with pytest.raises(SSFInputError, match="geometry_friction"):
        WHEAT.with_(geometry_friction="baffle")


@pytest.mark.parametrize("v_t", [0.05, 1e-5])    # Coulomb branch, viscous branch
def test_plane_own_friction_coefficient(v_t):
    """A Plane's own mu replaces mu_pw for the grains on it (the drum end-plate study): in the
    Coulomb branch a grain loses mu g dt of speed (0.3, not mu_pw 1.5), in the viscous branch
    still gamma_pw v dt / m; mu = 0 makes the plane frictionless in both branches (the viscous
    force is capped at mu |F_n| = 0). A negative mu is refused, naming it."""
    dv, dt = _first_step_on("wall", "wall", v_t, wall_mu=0.3)
    if v_t > 1e-3:
        assert dv == pytest.approx(-0.3 * GRAVITY * dt, rel=1e-6)
    else:
        assert dv == pytest.approx(-WHEAT.gamma_pw * v_t * dt / M, rel=1e-6)
    assert _first_step_on("wall", "wall", v_t, wall_mu=0.0)[0] == 0.0
    for bad in (-0.1, float("inf")):
        with pytest.raises(SSFInputError, match="mu must be a finite number >= 0"):
            Plane((0.0, 0.0), (0.0, 1.0), name="floor", mu=bad)
