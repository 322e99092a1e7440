"""Pure contact laws (docs/model.md sections 1.2-1.4, thesis Eq. 2.1, 2.4, 3.5).

Contract: each function is a `@ti.func` of overlap, relative velocity and parameters only; it
reads no field, so the same law serves particle-particle, particle-wall and particle-geometry
contacts and can be tested on two particles in isolation.
Sign convention: `n` is the unit normal pointing from the contact partner j towards particle i;
`v_rel = v_i - v_j` (at the contact point); the returned force acts on particle i (N).
"""
import taichi as ti


@ti.func
def normal_force(delta, v_rel_n, k_n, eta_n, clamp: ti.template()):
    """Magnitude (N, along n) of the linear spring-dashpot force F_n = k_n delta - eta_n v_n.

    delta: overlap (m, > 0 in contact); v_rel_n = (v_i - v_j) . n (m/s, < 0 approaching).
    clamp: if True the force is clipped at zero (no tensile dashpot pull at the end of contact).
    """
    f = k_n * delta - eta_n * v_rel_n
    if ti.static(clamp):
        f = ti.max(f, 0.0)
    return f


@ti.func
def tangential_force(v_t, f_n, mu, gamma):
    """Regularised Coulomb friction (Eq. 2.4): F_s = -min(gamma |v_t|, mu |F_n|) v_t/|v_t|.

    v_t: tangential relative velocity at the contact (m/s, vector); f_n: normal force (N).
    Returns (force vector on i, 1 if the viscous branch was active else 0).
    """
    speed = v_t.norm()
    f = ti.zero(v_t)
    viscous = 0
    if speed > 0:
        f_visc = gamma * speed
        f_coul = mu * ti.abs(f_n)
        mag = f_visc
        viscous = 1
        if f_coul < f_visc:
            mag = f_coul
            viscous = 0
        f = -mag / speed * v_t
    return f, viscous


@ti.func
def viscous_coefficient(gamma, inv_m_t, dt, bed, exponential: ti.template()):
    """Viscous friction coefficient (kg/s) applied over one step of length dt (s).

    explicit: gamma (thesis). exponential: gamma (1 - exp(-x)) / x with x = bed gamma inv_m_t dt,
    the mean force of the exact exponential decay of the slip over the step under a viscous
    force (rate gamma inv_m_t, 1/s), inv_m_t: tangential inverse mass of the contact point pair
    (1/kg; sum over bodies of 1/m + R^2/I), bed: bed factor that bounds a grain's several
    contacts (docs/model.md sections 1.4 and 1.6). Stable at any dt; -> gamma as dt -> 0."""
    g = gamma
    if ti.static(exponential):
        x = bed * gamma * inv_m_t * dt
        if x > 1e-6:
            g = gamma * (1.0 - ti.exp(-x)) / x
        else:
            g = gamma * (1.0 - 0.5 * x)
    return g


@ti.func
def cross2(a, b):
    """z-like component of the 2D cross product a x b for vectors in the (x, z) plane.

    2D convention: a vector (a0, a1) is (x, z); a scalar spin w > 0 is counter-clockwise as seen
    with x to the right and z up, so spin velocity at offset r is w * (-r1, r0).
    2D spins and torques are 1-vectors so that one code path serves both dimensions."""
    return a[0] * b[1] - a[1] * b[0]


@ti.func
def spin_velocity(w, r):
    """Velocity (m/s) of a point at offset r (m) from the centre of a body spinning at w (rad/s).
    3D: w x r. 2D: w scalar, counter-clockwise."""
    if ti.static(r.n == 2):
        return ti.Vector([-w[0] * r[1], w[0] * r[0]])
    else:
        return w.cross(r)


@ti.func
def torque(r, f):
    """Torque (N m) of force f applied at offset r: r x f (scalar in 2D)."""
    if ti.static(r.n == 2):
        return ti.Vector([cross2(r, f)])
    else:
        return r.cross(f)
