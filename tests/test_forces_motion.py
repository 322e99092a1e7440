"""Forces and torques on moving, spinning beds against an independent numpy brute force, and
momentum conservation of the integrator (docs/model.md section 1; thesis Eq. 2.1, 2.4, 3.5-3.7).

The older brute-force checks (test_grid.py) start from rest and every rotation test is one
grain on a floor, so a mutated engine with (i) grain-grain contacts using the wall friction
values, (ii) the partner's spin entering the slip with the wrong sign and (iii) the half-pair
reaction torque with the wrong sign passed the whole suite. Here:

- `reference()` sums, over all O(N^2) grain pairs, all grain-geometry pairs and all walls, the
  law written down from the documented equations (contact.py and material.py docstrings,
  docs/model.md sections 1.2-1.5), not from engine code:
    n from partner j to grain i, delta = r_i + r_j - |x_i - x_j| > 0,
    v_rel = v_i - v_j + w_i x (-r_i n) - w_j x (r_j n)       (2D: w x r = w (-r_z, r_x)),
    F_n = k_n delta - eta_n v_rel.n                         (clamped at 0 only if clamp_normal),
    v_t = v_rel - (v_rel.n) n,  F_t = -min(gamma_eff |v_t|, mu |F_n|) v_t/|v_t|,
    force F_n n + F_t on i and its opposite on a grain j; torque (-r_i n) x F_t on i and
    (r_j n) x (-F_t) on j; gravity m g on every grain.
  (mu, gamma) = (mu_pp, gamma_pp) between grains, (mu_pw, gamma_pw) against walls and geometry
  particles (mu: a plane's own coefficient where it has one); gamma_eff = gamma (explicit
  law) or its exponential-integration value, in the one helper `viscous_gamma`. Walls: plane /
  drum-mantle geometry written here in numpy, the wall material moving with its Rotation at the
  foot point x - gap n. Geometry particles: positions
  rotated with their Rotation, velocity the prescribed displacement over one step,
  (x(t+dt) - x(t)) / dt (docs/model.md section 1.5), no spin, no reaction.
- `Simulation.compute_forces()` of every entry of `KERNEL_VARIANTS` must equal it to 1e-9 of
  the largest force (float64, torques to 1e-9 of the largest torque) on random polydisperse
  beds with random velocities and spins in a turning drum with rotating geometry particles:
  2D and 3D, rotation on and off, explicit and exponential friction, clamped normal force;
  the test asserts that both friction branches occur for each contact kind (grain, geometry,
  wall) and that tensile (or clamped) normal forces occur.
- Hand-computable two-grain cases pin mu_pp/gamma_pp vs mu_pw/gamma_pw and the sign of the
  partner's spin.
- Zero-gravity spinning clusters: linear momentum exact to round-off; angular momentum obeys
  an exact discrete balance derived in `test_cluster_momentum_balance`.
"""
import math

import numpy as np
import pytest

from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.walls import DrumMantle, Plane, Rotation

pytestmark = pytest.mark.usefixtures("ti_cpu")

R0, M0 = WHEAT.radius, WHEAT.mass
G = 9.81
# friction values that differ strongly between pairs and walls (docs/model.md 1.1: 0.5/1.0 vs 1.5/3.0)
FRICTION = dict(mu_pp=0.3, gamma_pp=0.5, mu_pw=1.2, gamma_pw=3.0)
REL_TOL = 1e-9


def _variants():
    from ssf_taichi.engine import KERNEL_VARIANTS
    assert len(KERNEL_VARIANTS) >= 1
    return KERNEL_VARIANTS


def _simulation(model, variant, **kw):
    """A Simulation of one kernel variant; a variant that cannot be built fails the test."""
    from ssf_taichi.engine import Simulation
    sim = Simulation(model, overlap_limit=1e9, **variant, **kw)
    for key, val in variant.items():
        assert getattr(sim, key) == val, (key, variant)
    return sim


# ------------------------------------------------------------------ numpy reference

def viscous_gamma(gamma, inv_m_t, *, mat, dt):
    """Coefficient (kg/s) of the viscous branch, F = gamma_eff |v_t|, per contact.

    inv_m_t (M,): tangential inverse mass of the contact-point pair, sum over the moving bodies
    of 1/m + R^2/I (= 3.5/m for a spinning sphere, 1/m without rotation; a wall or geometry
    particle adds nothing). 'explicit' (thesis Eq. 2.4): gamma_eff = gamma. 'exponential'
    (contact.py viscous_coefficient, material.py tangential_integrator): the mean force of the
    exact exponential slip decay over the step, gamma_eff = gamma (1 - exp(-x)) / x with
    x = BED_FACTOR gamma inv_m_t dt. The one place to change if the law changes."""
    if not mat.exponential_friction:      # the material's reading of tangential_integrator
        return np.full_like(inv_m_t, gamma)
    from ssf_taichi.material import BED_FACTOR
    x = BED_FACTOR[bool(mat.rotation)] * gamma * inv_m_t * dt
    return gamma * -np.expm1(-x) / x


def spin_velocity(w, r):
    """Velocity (m/s) at offsets r (M, dim) of bodies spinning at w ((M,) in 2D, counter-
    clockwise in x-z; (M, 3) in 3D)."""
    if r.shape[1] == 2:
        return w[:, None] * np.stack([-r[:, 1], r[:, 0]], axis=1)
    return np.cross(w, r)


def moment(r, f):
    """r x f: (M,) in 2D (z-like component for vectors in the x-z plane), (M, 3) in 3D."""
    if r.shape[1] == 2:
        return r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0]
    return np.cross(r, f)


def rigid_rotate(rot, x, t):
    """Material points x (M, dim) of a body turning with Rotation `rot`, after time t (Rodrigues)."""
    c = np.asarray(rot.center, float)
    r = np.asarray(x, float) - c
    th = rot.omega * t
    cs, sn = math.cos(th), math.sin(th)
    if r.shape[1] == 2:
        return c + np.stack([cs * r[:, 0] - sn * r[:, 1], sn * r[:, 0] + cs * r[:, 1]], axis=1)
    a = np.asarray(rot.axis, float)
    a = a / np.linalg.norm(a)
    return c + r * cs + np.cross(a, r) * sn + np.outer(r @ a, a) * (1 - cs)


def rigid_velocity(rot, x):
    """Velocity omega x (x - c) (m/s) of material points x (M, dim) of Rotation `rot`."""
    r = np.asarray(x, float) - np.asarray(rot.center, float)
    if r.shape[1] == 2:
        return rot.omega * np.stack([-r[:, 1], r[:, 0]], axis=1)
    a = np.asarray(rot.axis, float)
    return rot.omega * np.cross(a / np.linalg.norm(a), r)


def geometry_velocity(rot, x_ref, t, dt):
    """Prescribed displacement over one step / dt (docs/model.md 2.3: geometry particles)."""
    return (rigid_rotate(rot, x_ref, t + dt) - rigid_rotate(rot, x_ref, t)) / dt


def wall_geometry(wall, x):
    """(gap (M,), unit normal into the domain (M, dim), wall material velocity (M, dim)) for
    grain centres x, written from the wall definitions in walls.py (not its code)."""
    x = np.asarray(x, float)
    if isinstance(wall, Plane):
        nrm = np.asarray(wall.normal, float)
        nrm = nrm / np.linalg.norm(nrm)
        gap = (x - np.asarray(wall.point, float)) @ nrm
        n = np.broadcast_to(nrm, x.shape)
        rot = wall.rotation
    elif isinstance(wall, DrumMantle):
        rot = wall.rotation
        r = x - np.asarray(rot.center, float)
        if x.shape[1] == 3:
            a = np.asarray(rot.axis, float)
            a = a / np.linalg.norm(a)
            r = r - np.outer(r @ a, a)
        rho = np.linalg.norm(r, axis=1)
        n = -r / rho[:, None]
        gap = wall.radius - rho
    else:
        raise TypeError(f"no numpy geometry for wall type {type(wall).__name__}")
    foot = x - gap[:, None] * n
    v = rigid_velocity(rot, foot) if rot is not None else np.zeros_like(x)
    return gap, n, v


def contact_law(delta, n, v_rel, mat, mu, gamma_eff):
    """Eq. 2.1 and 2.4 for M contacts. delta (M,), n (M, dim) towards i, v_rel (M, dim) the
    relative contact-point velocity. Returns (force on i, F_n (M,), F_t (M, dim), branch (M,)
    with 1 viscous / 0 Coulomb / -1 no slip, relative distance between the branches (M,),
    F_n before any clamping (M,))."""
    vn = np.einsum("ij,ij->i", v_rel, n)
    fn_raw = mat.k_n * delta - mat.eta_n * vn
    fn = np.maximum(fn_raw, 0.0) if mat.clamp_normal else fn_raw
    vt = v_rel - vn[:, None] * n
    speed = np.linalg.norm(vt, axis=1)
    f_visc = gamma_eff * speed
    f_coul = mu * np.abs(fn)
    mag = np.minimum(f_visc, f_coul)
    slip = speed > 0
    ft = np.zeros_like(vt)
    ft[slip] = -(mag[slip] / speed[slip])[:, None] * vt[slip]
    branch = np.where(slip, np.where(f_visc <= f_coul, 1, 0), -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        margin = np.where(slip, np.abs(f_visc - f_coul) / np.maximum(f_visc, f_coul), np.inf)
    return fn[:, None] * n + ft, fn, ft, branch, margin, fn_raw


def reference(st, mat, gravity, walls, geom, dt):
    """Brute-force forces and torques on the grains of state `st` (dict x, v, radius, mass,
    optional w), with geometry `geom` = dict(x, v, radius) or None and `walls`, for a step dt
    (s; it enters the exponential friction law). Returns dict f (N, dim),
    tq ((N,) 2D / (N, 3) 3D, or None without rotation) and `contacts`: per kind ('pair',
    'geometry', 'wall') a dict of i, j, delta, n, fn, fn_raw, ft, branch, margin, gap_margin."""
    x, v, r, m = st["x"], st["v"], st["radius"], st["mass"]
    n_g, dim = x.shape
    spin = mat.rotation
    w = st["w"] if spin else None
    f = m[:, None] * np.asarray(gravity, float)[None, :]
    tq = (np.zeros(n_g) if dim == 2 else np.zeros((n_g, 3))) if spin else None
    contacts = {}

    spin_factor = 1.0 + (2.5 if spin else 0.0)      # 1 + R^2 m / I, I = 0.4 m R^2

    def apply(kind, i, j, delta, n, v_rel, mu, gamma, reaction, rs):
        inv_m_t = spin_factor * (1.0 / m[i] + (1.0 / m[j] if reaction else 0.0))
        gamma = viscous_gamma(gamma, inv_m_t, mat=mat, dt=dt)
        if spin:
            v_rel = v_rel + spin_velocity(w[i], -r[i, None] * n)
            if reaction:
                v_rel = v_rel - spin_velocity(w[j], r[j, None] * n)
        fc, fn, ft, branch, margin, fn_raw = contact_law(delta, n, v_rel, mat, mu, gamma)
        np.add.at(f, i, fc)
        if spin:
            np.add.at(tq, i, moment(-r[i, None] * n, ft))
        if reaction:
            np.add.at(f, j, -fc)
            if spin:
                np.add.at(tq, j, moment(r[j, None] * n, -ft))
        contacts[kind] = dict(i=i, j=j, delta=delta, n=n, fn=fn, fn_raw=fn_raw, ft=ft,
                              branch=branch, margin=margin, gap_margin=np.abs(delta) / rs)

    # grain pairs i < j
    iu, ju = np.triu_indices(n_g, 1)
    dx = x[iu] - x[ju]
    dist = np.linalg.norm(dx, axis=1)
    rs = r[iu] + r[ju]
    sel = dist < rs
    i, j = iu[sel], ju[sel]
    n = dx[sel] / dist[sel, None]
    apply("pair", i, j, rs[sel] - dist[sel], n, v[i] - v[j], mat.mu_pp, mat.gamma_pp, True,
          rs[sel])
    # geometry particles (partner velocity prescribed, no spin, no reaction)
    if geom is not None and len(geom["x"]):
        gx, gv, gr = geom["x"], geom["v"], geom["radius"]
        ii, kk = np.meshgrid(np.arange(n_g), np.arange(len(gx)), indexing="ij")
        ii, kk = ii.ravel(), kk.ravel()
        dx = x[ii] - gx[kk]
        dist = np.linalg.norm(dx, axis=1)
        rs = r[ii] + gr[kk]
        sel = dist < rs
        i, k = ii[sel], kk[sel]
        n = dx[sel] / dist[sel, None]
        apply("geometry", i, k, rs[sel] - dist[sel], n, v[i] - gv[k], mat.mu_pw, mat.gamma_pw,
              False, rs[sel])
    # walls
    parts = []
    for wall in walls:
        gap, n, vw = wall_geometry(wall, x)
        sel = r - gap > 0
        own = getattr(wall, "mu", None)                     # a plane's own Coulomb coefficient
        mu = mat.mu_pw if own is None else own
        parts.append((np.flatnonzero(sel), r[sel] - gap[sel], n[sel], v[sel] - vw[sel],
                      np.full(int(sel.sum()), mu)))
    if parts:
        i = np.concatenate([p[0] for p in parts])
        apply("wall", i, i, np.concatenate([p[1] for p in parts]),
              np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]),
              np.concatenate([p[4] for p in parts]), mat.gamma_pw, False, r[i])
    return dict(f=f, tq=tq, contacts=contacts)


# ------------------------------------------------------------------ random beds in a turning drum

DRUM_OMEGA = 0.4            # rad/s (wall speed 8-12 mm/s, comparable to the grains' speeds)
GEOM_ROT = {2: Rotation(center=(0.004, -0.003), omega=-0.8),
            3: Rotation(center=(0.003, 0.001, -0.002), omega=-0.8, axis=(0.3, 1.0, 0.2))}
N_GEOM = 8


def _random_bed(dim, mat, seed, speed=1.0):
    """Polydisperse grains (r in 0.85..1.15 r0, m in 0.7..1.4 m0) placed at random in a drum
    (2D: circle R = 30 mm; 3D: cylinder R = 20 mm about y, L = 30 mm with turning end plates,
    the back one with its own Coulomb coefficient 0.4 instead of mu_pw),
    overlapping each other by up to 18 % of the contact distance, the walls by up to 0.3 r and
    a line of N_GEOM geometry particles (radius 0.6 r0) on a second Rotation about an
    off-centre (3D: oblique) axis; two grains per geometry particle are placed touching it
    first. Velocities and spins are random with magnitudes spread over two
    decades (0.001..0.06 m/s x `speed`, spins up to ~25 rad/s x `speed`) so both friction
    branches occur.
    Returns (model, dict of numpy inputs)."""
    rng = np.random.default_rng(seed)
    R, L = (0.03, None) if dim == 2 else (0.02, 0.03)
    drum = Rotation(center=(0.0,) * dim, omega=DRUM_OMEGA, axis=(0.0, 1.0, 0.0))
    walls = [DrumMantle(R, drum)]
    if dim == 3:
        walls += [Plane((0.0, -L / 2, 0.0), (0.0, 1.0, 0.0), rotation=drum, name="front"),
                  Plane((0.0, L / 2, 0.0), (0.0, -1.0, 0.0), rotation=drum, name="back", mu=0.4)]
    rg = 0.6 * R0
    if dim == 2:
        g0, gdir = np.array([-0.012, -0.006]), np.array([0.8, 0.6])
    else:
        g0, gdir = np.array([-0.008, -0.006, -0.004]), np.array([0.6, 0.3, 0.742])
    gdir = gdir / np.linalg.norm(gdir)
    gx = g0 + np.arange(N_GEOM)[:, None] * 1.6 * rg * gdir
    n_target = 110 if dim == 2 else 170
    xs, rs = [], []
    for k in range(200000):
        if len(xs) == n_target:
            break
        ri = R0 * rng.uniform(0.85, 1.15)
        if k < 6 * N_GEOM:     # next to a geometry particle, overlapping it by 0..10 %
            u = rng.standard_normal(dim)
            p = gx[(k // 3) % N_GEOM] + rng.uniform(0.9, 1.0) * (ri + rg) * u / np.linalg.norm(u)
        elif dim == 2:
            p = rng.uniform(-R, R, 2)
        else:
            p = np.array([rng.uniform(-R, R), rng.uniform(-L / 2, L / 2), rng.uniform(-R, R)])
        if any(w.gap_np(p[None], 0.0)[0] < 0.7 * ri for w in walls):
            continue
        if np.any(np.linalg.norm(gx - p, axis=1) < 0.8 * (ri + rg)):
            continue
        if xs and np.any(np.linalg.norm(np.array(xs) - p, axis=1) < 0.82 * (np.array(rs) + ri)):
            continue
        xs.append(p)
        rs.append(ri)
    x, r = np.array(xs), np.array(rs)
    n = len(x)
    assert n == n_target
    m = M0 * rng.uniform(0.7, 1.4, n)
    mag = lambda: 10 ** rng.uniform(-1.5, 0.3, n)[:, None]   # noqa: E731
    v = 0.03 * speed * rng.standard_normal((n, dim)) * mag()
    w = (0.03 * speed / R0) * rng.standard_normal((n, 1 if dim == 2 else 3)) * mag()
    w = w[:, 0] if dim == 2 else w
    # the three shallowest pair contacts separate fast: the unclamped dashpot pulls (F_n < 0),
    # the clamped law cuts it at 0
    iu, ju = np.triu_indices(n, 1)
    dx = x[iu] - x[ju]
    delta = r[iu] + r[ju] - np.linalg.norm(dx, axis=1)
    touching = np.flatnonzero(delta > 0)
    for k in touching[np.argsort(delta[touching])[:3]]:
        v[iu[k]] += 0.15 * dx[k] / np.linalg.norm(dx[k])
    b = ModelBuilder(dim, mat, gravity=G)
    for wall in walls:
        b.add_wall(wall)
    b.add_geometry(gx, radius=rg, motion=b.add_motion(GEOM_ROT[dim]))
    b.add_grains(x, v=v, radius=r, mass=m)
    lo = -np.array([R, R] if dim == 2 else [R, L / 2, R])
    model = b.finalize(lo, -lo, check_overlap=False, overlap_tolerance=0.2)
    return model, dict(x=x, v=v, w=w, radius=r, mass=m, geom_ref=gx, geom_radius=np.full(N_GEOM, rg),
                       walls=walls)


CONFIGS = {  # name: (dim, rotation, clamp_normal, tangential_integrator)
    "2d-spin": (2, True, False, "exponential"),
    "3d-spin": (3, True, False, "exponential"),
    "2d-spin-explicit": (2, True, False, "explicit"),
    "3d-nospin-clamped-explicit": (3, False, True, "explicit"),
}


def _material(rotation, clamp=False, integrator="explicit"):
    return WHEAT.with_(rotation=rotation, clamp_normal=clamp, velocity_estimate="lagged",
                       tangential_integrator=integrator, **FRICTION)


def _compare(sim, bed, mat, label):
    """compute_forces() of `sim` against the reference at the sim's current time; returns the
    reference (for the branch statistics)."""
    t, dt = sim.t, sim.dt
    sim.set_velocities(bed["v"], bed["w"] if mat.rotation else None)
    got = sim.compute_forces()          # also moves the geometry particles to time t
    st = sim.state()
    np.testing.assert_array_equal(st["radius"], bed["radius"])
    gx = rigid_rotate(GEOM_ROT[sim.dim], bed["geom_ref"], t)
    np.testing.assert_allclose(st["geom_x"], gx, rtol=0, atol=1e-15)
    ref_in = dict(x=st["x"], v=bed["v"], radius=bed["radius"], mass=bed["mass"], w=bed["w"])
    geom = dict(x=gx, v=geometry_velocity(GEOM_ROT[sim.dim], bed["geom_ref"], t, dt),
                radius=bed["geom_radius"])
    ref = reference(ref_in, mat, sim.model.gravity, bed["walls"], geom, dt)
    scale = np.abs(ref["f"]).max()
    err = np.abs(got["f"] - ref["f"]).max()
    assert err <= REL_TOL * scale, f"{label}: force error {err:.3g} N of {scale:.3g} N"
    if mat.rotation:
        tq_ref = ref["tq"].reshape(got["tq"].shape)
        tscale = np.abs(tq_ref).max()
        terr = np.abs(got["tq"] - tq_ref).max()
        assert terr <= REL_TOL * tscale, f"{label}: torque error {terr:.3g} of {tscale:.3g} N m"
    else:
        assert "tq" not in got
    return ref


@pytest.fixture(scope="module")
def beds():
    """One random bed per configuration (numpy only: no field outlives the module)."""
    out = {}
    for k, (name, (dim, rot, clamp, integ)) in enumerate(CONFIGS.items()):
        mat = _material(rot, clamp, integ)
        # the exponential law weakens the viscous branch (gamma_eff ~ 0.1-0.4 gamma at the
        # default dt): faster slips there so that the Coulomb branch occurs as well
        model, bed = _random_bed(dim, mat, seed=29 + k, speed=3.0 if integ == "exponential" else 1.0)
        out[name] = (mat, model, bed)
    return out


@pytest.mark.parametrize("config", list(CONFIGS))
def test_forces_equal_brute_force_every_variant(beds, config):
    """Every kernel variant's forces and torques equal the numpy reference to 1e-9 of the
    largest value, on a moving, spinning bed at t = 0 and (first variant, with spin) again
    after a few steps, when the geometry particles have turned."""
    mat, model, bed = beds[config]
    for k, variant in enumerate(_variants()):
        sim = _simulation(model, variant)
        ref = _compare(sim, bed, mat, f"{config} {variant}")
        if k == 0 and mat.rotation:
            sim.advance(7, check=False)
            assert sim.t > 0
            _compare(sim, bed, mat, f"{config} {variant} at t = {sim.t:.3g} s")
        del sim
    # the sample exercises what the comparison is meant to cover (computed in the reference)
    c = ref["contacts"]
    for kind in ("pair", "geometry", "wall"):
        br = c[kind]["branch"]
        assert np.count_nonzero(br == 1) >= 3, (config, kind, "viscous", br)
        assert np.count_nonzero(br == 0) >= 3, (config, kind, "Coulomb", br)
        # no contact so close to a branch switch or to touching that round-off could flip it
        assert c[kind]["margin"].min() > 1e-6 and c[kind]["gap_margin"].min() > 1e-9, kind
    assert len(c["pair"]["i"]) > 0.5 * len(bed["x"])    # a dense bed
    if mat.clamp_normal:   # some contacts pull (separating fast at small overlap) and are clamped
        assert sum(np.count_nonzero(c[k]["fn_raw"] < 0) for k in c) >= 2
    else:
        assert sum(np.count_nonzero(c[k]["fn"] < 0) for k in c) >= 2
    if CONFIGS[config][0] == 3:
        walls_hit = {tuple(np.round(n, 6)) for n in c["wall"]["n"] if abs(n[1]) > 0.99}
        assert len(walls_hit) == 2, "both turning end plates are touched"


def test_geometry_velocity_is_the_step_displacement():
    """The reference's geometry velocity (SPEC: prescribed displacement / dt) differs from the
    rigid-body velocity omega x (x - c) at t by O(omega dt) only: a check of the reference."""
    rot = GEOM_ROT[3]
    x = np.array([[0.01, 0.0, 0.005], [-0.004, 0.002, 0.008]])
    dt = 1e-5
    vg = geometry_velocity(rot, x, 0.0, dt)
    vr = rigid_velocity(rot, x)
    rel = np.linalg.norm(vg - vr, axis=1) / np.linalg.norm(vr, axis=1)
    assert np.all(rel < abs(rot.omega) * dt) and np.all(rel > 0.1 * abs(rot.omega) * dt)


# ------------------------------------------------------------------ hand-computable cases

DELTA = 2e-4                          # m: F_n = k_n delta = 0.025 N at rest
FN = WHEAT.k_n * DELTA


def _hand_model(spins):
    """2D, no gravity, rotation on, lagged, explicit friction (gamma_eff = gamma), at rest except
    for spins. Far apart from each other:
      grains 0, 1: pair along x (1 at +x), spins (0, W1): viscous (W1 r gamma_pp < mu_pp F_n)
      grains 2, 3: pair along x, spins (0, W2): Coulomb
      grains 4, 5: pair along x, spins (W1, 0): the spin on the lower id
      grain 6: on a floor plane z = 0, spin W1
      grain 7: on a static geometry particle below it, spin W1
    `spins` = (W1, W2), signs included."""
    W1, W2 = spins
    d = 2 * R0
    x = np.array([[0.00, 0.03], [d - DELTA, 0.03], [0.04, 0.03], [0.04 + d - DELTA, 0.03],
                  [0.08, 0.03], [0.08 + d - DELTA, 0.03],
                  [0.00, R0 - DELTA], [0.04, 0.06 + d - DELTA]])
    w = np.array([0.0, W1, 0.0, W2, W1, 0.0, W1, W1])
    b = ModelBuilder(2, _material(True), gravity=0.0)
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
    b.add_geometry([[0.04, 0.06]], radius=R0)
    b.add_grains(x, w=w)
    return b.finalize((-0.01, -0.005), (0.1, 0.08), check_overlap=False)


def _hand_expected(spins):
    """Forces f (8, 2) and torques (8,) by hand. Pair (j at -x of i ... here grain a at x_a,
    grain b = a + (d - delta) x-hat): for the lower id i = a, j = b, n = (x_i - x_j)/|.| = -x-hat.
    Slip of i against j: v_t = w_i x (-r n) - w_j x (r n); with -r n = (r, 0): w x (r, 0) =
    (0, w r); with r n = (-r, 0): w x (-r, 0) = (0, -w r). So v_t = (0, (w_i + w_j) r) and
    F_t on i = -(0, s) with s = sign * min(gamma |w_i + w_j| r, mu F_n). Torque on i:
    (r, 0) x (0, -s) = -r s; on j: (-r, 0) x (0, s) = -r s (both turn the other way than the
    driving spin: meshing gears)."""
    W1, W2 = spins
    mat = _material(True)
    f = np.zeros((8, 2))
    tq = np.zeros(8)

    def pair(a, b, wsum, mu, gamma):
        s = math.copysign(min(gamma * abs(wsum) * R0, mu * FN), wsum)
        f[a] = [-FN, -s]     # n = -x-hat on the lower id a (it sits at -x)
        f[b] = [FN, s]
        tq[a] = tq[b] = -R0 * s
        return gamma * abs(wsum) * R0 <= mu * FN

    branches = [pair(0, 1, W1, mat.mu_pp, mat.gamma_pp), pair(2, 3, W2, mat.mu_pp, mat.gamma_pp),
                pair(4, 5, W1, mat.mu_pp, mat.gamma_pp)]
    # grain 6 on the floor: n = +z, contact point -r n = (0, -r): v = w x (0, -r) = (w r, 0)
    s = math.copysign(min(mat.gamma_pw * abs(W1) * R0, mat.mu_pw * FN), W1)
    f[6] = [-s, FN]
    tq[6] = moment(np.array([[0.0, -R0]]), np.array([[-s, 0.0]]))[0]   # = -r s
    branches.append(mat.gamma_pw * abs(W1) * R0 <= mat.mu_pw * FN)
    # grain 7 on a static geometry particle below it: same geometry as the floor
    f[7] = [-s, FN]
    tq[7] = tq[6]
    return f, tq, branches


SPIN_CASES = {"positive": (2.0, 20.0), "negative": (-2.0, -20.0)}


@pytest.mark.parametrize("case", list(SPIN_CASES))
def test_hand_two_grain_cases_every_variant(case):
    """Hand numbers (W1 = 2 rad/s, W2 = 20 rad/s, r = 2.45 mm, F_n = 0.025 N):
    pair 0-1 viscous: gamma_pp W1 r = 2.45e-3 N (mu_pp F_n = 7.5e-3 N cap not reached; with the
    wall values it would be 1.47e-2 N); pair 2-3 Coulomb: mu_pp F_n = 7.5e-3 N (wall values:
    3.0e-2 N); the partner's spin drives i's slip with the sign of w_j (a flipped sign would
    reverse F_t and both torques); floor and geometry contacts use gamma_pw: 1.47e-2 N."""
    spins = SPIN_CASES[case]
    model = _hand_model(spins)
    f_want, tq_want, branches = _hand_expected(spins)
    assert branches == [True, False, True, True]
    sgn = math.copysign(1.0, spins[0])
    # literal numbers, so the expectations above cannot share a mistake with the reference
    assert f_want[1, 1] == pytest.approx(sgn * 2.45e-3, rel=1e-12)
    assert f_want[3, 1] == pytest.approx(sgn * 7.5e-3, rel=1e-12)
    assert f_want[6, 0] == pytest.approx(-sgn * 1.47e-2, rel=1e-12)
    # the reference agrees with the hand numbers
    st = dict(x=model.x, v=model.v, w=model.w, radius=model.radius, mass=model.mass)
    geom = dict(x=model.geom_ref, v=np.zeros((1, 2)), radius=model.geom_radius)
    ref = reference(st, model.material, model.gravity, model.walls, geom, dt=1e-5)
    np.testing.assert_allclose(ref["f"], f_want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ref["tq"], tq_want, rtol=0, atol=1e-18)
    for variant in _variants():
        sim = _simulation(model, variant)
        got = sim.compute_forces()
        np.testing.assert_allclose(got["f"], f_want, rtol=0, atol=1e-12 * FN,
                                   err_msg=f"forces, {variant}")
        np.testing.assert_allclose(got["tq"][:, 0], tq_want, rtol=0, atol=1e-12 * FN * R0,
                                   err_msg=f"torques, {variant}")
        del sim


def test_hand_case_discriminates():
    """The hand numbers tell the laws apart: with the pair and wall friction values swapped
    every tested force changes by > 40 %; with the partner's spin entering with the wrong sign
    the slip of pairs 0-1 and 2-3 (spin on the higher id j only) reverses, and so do F_t and
    both torques, while pair 4-5 (spin on the lower id i) is unchanged: both placements are
    needed because the kernels visit a pair from the lower id (half pairs) or from both."""
    mat = _material(True)
    W1, W2 = SPIN_CASES["positive"]
    pp_visc, pw_visc = mat.gamma_pp * W1 * R0, mat.gamma_pw * W1 * R0
    pp_coul, pw_coul = mat.mu_pp * FN, mat.mu_pw * FN
    assert abs(pw_visc - pp_visc) > 0.4 * pp_visc and pw_visc < pw_coul
    assert abs(min(mat.gamma_pw * W2 * R0, pw_coul) - pp_coul) > 0.4 * pp_coul
    f, tq, _b = _hand_expected((W1, W2))
    assert f[1, 1] > 0 and f[3, 1] > 0 and f[5, 1] > 0
    assert tq[0] < 0 and tq[1] < 0        # the driven grain turns against the driver


# ------------------------------------------------------------------ conservation (no gravity)

def _cluster(dim, seed):
    """45 (3D) / 40 (2D) polydisperse grains on a jittered lattice at spacing 1.03 d, moving
    towards their centre at up to 0.12 m/s plus random 0.03 m/s, random spins ~10 rad/s; no
    walls, no gravity, rotation on, lagged. A wall-free material still has gamma_pw: set low so
    the default dt is limited by the pair contacts (1.5e-5 s)."""
    rng = np.random.default_rng(seed)
    per, keep = (8, 40) if dim == 2 else (5, 45)
    g = (np.arange(per) - (per - 1) / 2) * 1.03 * 2 * R0
    x = np.stack([a.ravel() for a in np.meshgrid(*[g] * dim, indexing="ij")], 1)
    x = x[np.argsort(np.linalg.norm(x, axis=1), kind="stable")[:keep]]   # the most central
    x = x - x.mean(0) + 0.02 * R0 * rng.standard_normal(x.shape)
    n = len(x)
    r = R0 * rng.uniform(0.97, 1.0, n)
    m = M0 * rng.uniform(0.8, 1.25, n)
    v = -0.12 * x / np.linalg.norm(x, axis=1).max() + 0.03 * rng.standard_normal((n, dim))
    v -= (m[:, None] * v).sum(0) / m.sum()            # zero total momentum: a harder test
    w = (0.025 / R0) * rng.standard_normal((n,) if dim == 2 else (n, 3))
    mat = WHEAT.with_(rotation=True, velocity_estimate="lagged", mu_pp=0.3, gamma_pp=0.5,
                      gamma_pw=0.5)
    b = ModelBuilder(dim, mat, gravity=0.0)
    b.add_grains(x, v=v, radius=r, mass=m, w=w)
    model = b.finalize(np.full(dim, -0.03), np.full(dim, 0.03))
    return model


def _momenta(st, m, dim):
    """Linear momentum (dim,), angular momentum about the origin (scalar in 2D, (3,) in 3D) and
    their magnitude scales sum m |v|, sum (m |x| |v| + I |w|)."""
    x, v, w, r = st["x"], st["v"], st["w"], st["radius"]
    inertia = 0.4 * m * r ** 2
    p = (m[:, None] * v).sum(0)
    orb = moment(x, m[:, None] * v)
    spin = inertia * w if dim == 2 else inertia[:, None] * w
    L = (orb + spin).sum(0)
    wn = np.abs(w) if dim == 2 else np.linalg.norm(w, axis=1)
    p_scale = (m * np.linalg.norm(v, axis=1)).sum()
    l_scale = (m * np.linalg.norm(x, axis=1) * np.linalg.norm(v, axis=1) + inertia * wn).sum()
    return p, L, p_scale, l_scale


N_STEPS = 2000


@pytest.mark.parametrize("dim", [2, 3])
def test_cluster_momentum_balance(dim):
    """Zero gravity, no walls, a colliding spinning cluster, every kernel variant.

    What the scheme conserves exactly (state as given: x^k = x(k dt), v^{k-1/2}, w^{k-1/2}):
      v^{k+1/2} = v^{k-1/2} + dt F^k/m, w^{k+1/2} = w^{k-1/2} + dt T^k/I, x^{k+1} = x^k + dt v^{k+1/2}.
    Linear momentum P_k = sum m v^{k-1/2}: P_{k+1} - P_k = dt sum_i F_i^k = 0, since each contact
    adds equal and opposite forces: exact up to round-off.
    Angular momentum L_k = sum (m x^k x v^{k-1/2} + I w^{k-1/2}): because x^{k+1} - x^k is
    parallel to v^{k+1/2}, m x^{k+1} x v^{k+1/2} = m x^k x v^{k+1/2}, so
      L_{k+1} - L_k = dt sum_i (x_i^k x F_i^k + T_i^k)      exactly (no O(dt) error).
    Per contact (i, j): (x_i - x_j) x F_c + (-r_i n) x F_t + (r_j n) x (-F_t)
      = |x_i - x_j| n x F_t - (r_i + r_j) n x F_t = -delta n x F_t.
    The tangential pair acts at the two surface points x_i - r_i n and x_j + r_j n, which are
    delta apart, so this DEM model does not conserve L even in the continuous limit: it changes
    by the couple -delta n x F_t of every contact (a model property, O(delta/r), not a scheme
    error). Asserted: L_K - L_0 = sum_k dt sum_c (-delta n x F_t) (from the reference forces at
    each state) to 1e-10 of the momentum scale; the couple itself is far above that tolerance,
    so the check is not vacuous; P exact to 1e-12."""
    model = _cluster(dim, seed=3 + dim)
    m = model.mass
    assert 35 <= model.n_grains <= 60, model.n_grains
    for variant in _variants():
        sim = _simulation(model, variant)
        dt = sim.dt
        st = sim.state()
        st["mass"] = m
        p0, L0, p_scale, l_scale = _momenta(st, m, dim)
        assert p_scale > 0 and l_scale > 0
        L_pred = np.array(L0, dtype=float)
        couple_abs = 0.0
        contact_steps = 0
        slip_steps = 0
        dev_L = dev_p = 0.0
        for _ in range(N_STEPS):
            ref = reference(st, model.material, model.gravity, [], None, dt)
            c = ref["contacts"]["pair"]
            # the balance uses the reference forces; they must be the engine's too: sum F = 0
            couple = moment(-c["delta"][:, None] * c["n"], c["ft"]).sum(0) if len(c["i"]) else 0.0
            L_pred = L_pred + dt * couple
            couple_abs += dt * np.abs(c["delta"] * np.linalg.norm(c["ft"], axis=1)).sum()
            contact_steps += len(c["i"])
            slip_steps += np.count_nonzero(c["branch"] >= 0)
            sim.advance(1, check=False)
            st = sim.state()
            st["mass"] = m
            p, L, _, _ = _momenta(st, m, dim)
            dev_p = max(dev_p, np.abs(p - p0).max())
            dev_L = max(dev_L, np.abs(L - L_pred).max())
        tag = f"{dim}D {variant}"
        assert contact_steps > 4 * N_STEPS and slip_steps > 2 * N_STEPS, (tag, contact_steps, slip_steps)
        assert dev_p <= 1e-12 * p_scale, f"{tag}: linear momentum drift {dev_p:.3g} of {p_scale:.3g}"
        assert dev_L <= 1e-10 * l_scale, f"{tag}: angular momentum balance off by {dev_L:.3g} of {l_scale:.3g}"
        # the model couple is resolved: it moved L by far more than the tolerance
        assert np.abs(L - L0).max() > 1e3 * 1e-10 * l_scale, tag
        assert np.abs(L - L0).max() <= couple_abs * (1 + 1e-9), tag
        del sim
