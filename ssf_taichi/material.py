"""Contact material parameters (docs/model.md sections 1.1-1.2 and 1.6) and the time-step limits they imply.

Contract: `Material` is a frozen dataclass in SI units; `time_step_limits(material)` returns the
analytic contact times and explicit stability limits, `default_dt` the step a run uses when the
user gives none, and `check_dt` refuses a user step above the stability limit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, asdict, replace

from .constants import INERTIA_FACTOR
from .errors import SSFInputError

#: default dt = SAFETY_TANGENTIAL * (tangential limit) at most, and t_n / STEPS_PER_CONTACT at most
SAFETY_TANGENTIAL = 0.9
#: a grain in a packed bed has several contacts, so the largest eigenvalue of the explicit
#: viscous tangential term exceeds the single-contact rate: `verify` measured lambda_max =
#: 1.8 (no spin) and 2.3 (spin) x the single-wall rate in a settled drum bed; the limits use
#: these factors rounded up
BED_FACTOR = {False: 2.0, True: 2.5}
STEPS_PER_CONTACT = 100      # thesis: dt = 2e-5 s ~ t_n / 100
MIN_STEPS_PER_CONTACT = 10   # a user dt giving fewer steps per contact than this is refused
TANGENTIAL_INTEGRATORS = ("auto", "exponential", "explicit")
#: how the Coulomb cap of Eq. 2.4 reads the normal force (docs/model.md section 1.3)
FRICTION_CAPS = ("abs", "compressive")
#: friction pair of grains against geometry particles (baffles): wall or grain values (section 1.3)
GEOMETRY_FRICTIONS = ("wall", "grain")


@dataclass(frozen=True)
class Material:
    """Grain and wall contact parameters (SI).

    d_p: grain diameter, m. mass: grain mass, kg. k_n: normal stiffness, N/m. eta_n: normal
    damping, kg/s. mu_pp / gamma_pp: dynamic (-) and viscous (kg/s) particle-particle friction.
    mu_pw / gamma_pw: same against walls and geometry particles. rotation: integrate spins
    (I = 2/5 m r^2). clamp_normal: clip the normal force at zero (no attraction while the
    dashpot pulls) instead of the thesis' unclamped law. velocity_estimate: 'lagged' evaluates
    the damping terms at the lagged half-step velocity v(t - dt/2) (thesis leap-frog);
    'predicted' at v(t - dt/2) + a(t - dt) dt/2, a second-order estimate of v(t).
    tangential_integrator: 'exponential' integrates the viscous friction branch over the step as
    the exact exponential decay of the slip, with a bed factor, so it is stable at any dt
    (docs/model.md section 1.4: gamma_eff = gamma (1 - exp(-x)) / x, x = BED lambda dt);
    'explicit' is the thesis' forward evaluation gamma |v_t|, stable for BED lambda dt < 2;
    'auto' (default) is explicit without rotation (the thesis' scheme, stable at t_n/100) and
    exponential with rotation (where the explicit term would need a 4x smaller step).
    friction_cap: 'abs' (default, the thesis' Eq. 2.4 as printed) caps friction at mu |F_n|, so
    friction still acts while the unclamped dashpot pulls at the end of a contact; 'compressive'
    caps it at mu max(F_n, 0), no friction while the contact pulls (docs/model.md section 1.3).
    geometry_friction: friction of grains against geometry particles (baffles): 'wall' (default,
    mu_pw and gamma_pw, a Decision) or 'grain' (mu_pp and gamma_pp, for studies of the baffles).
    """
    d_p: float = 4.9e-3
    mass: float = 7.2e-5
    k_n: float = 125.0
    eta_n: float = 0.079
    mu_pp: float = 0.5
    gamma_pp: float = 1.0
    mu_pw: float = 1.5
    gamma_pw: float = 3.0
    rotation: bool = False
    clamp_normal: bool = False
    velocity_estimate: str = "predicted"
    tangential_integrator: str = "auto"
    friction_cap: str = "abs"
    geometry_friction: str = "wall"

    def __post_init__(self):
        for name in ("d_p", "mass", "k_n"):
            if not getattr(self, name) > 0:
                raise SSFInputError(f"{name} must be > 0; got {getattr(self, name)}")
        for name in ("eta_n", "mu_pp", "gamma_pp", "mu_pw", "gamma_pw"):
            if getattr(self, name) < 0:
                raise SSFInputError(f"{name} must be >= 0; got {getattr(self, name)}")
        if self.velocity_estimate not in ("lagged", "predicted", "predicted_all"):
            raise SSFInputError("velocity_estimate must be 'lagged', 'predicted' or 'predicted_all'; "
                                f"got {self.velocity_estimate!r}")
        if self.tangential_integrator not in TANGENTIAL_INTEGRATORS:
            raise SSFInputError("tangential_integrator must be one of "
                                f"{', '.join(TANGENTIAL_INTEGRATORS)}; got {self.tangential_integrator!r}")
        if self.friction_cap not in FRICTION_CAPS:
            raise SSFInputError(f"friction_cap must be one of {', '.join(FRICTION_CAPS)}; got {self.friction_cap!r}")
        if self.geometry_friction not in GEOMETRY_FRICTIONS:
            raise SSFInputError(f"geometry_friction must be one of {', '.join(GEOMETRY_FRICTIONS)}; "
                                f"got {self.geometry_friction!r}")
        if self.eta_n ** 2 >= 4 * self.k_n * self.mass / 2 and self.eta_n > 0:
            m_eff = self.mass / 2
            raise SSFInputError(
                f"eta_n = {self.eta_n} kg/s overdamps a grain pair (must be < 2 sqrt(k_n m_eff) "
                f"= {2 * math.sqrt(self.k_n * m_eff):.4g} kg/s)")

    @property
    def exponential_friction(self) -> bool:
        """Whether the viscous friction branch is integrated exponentially (see the class doc)."""
        if self.tangential_integrator == "auto":
            return bool(self.rotation)
        return self.tangential_integrator == "exponential"

    @property
    def spin_factor(self) -> float:
        """Tangential inverse mass of a contact point per unit 1/m: 1 + R^2 m / I = 3.5 for a
        spinning solid sphere, 1 without rotation."""
        return 1.0 + (1.0 / INERTIA_FACTOR if self.rotation else 0.0)

    @property
    def radius(self) -> float:
        return 0.5 * self.d_p

    @property
    def inertia(self) -> float:
        """Moment of inertia of a solid sphere, kg m^2."""
        return INERTIA_FACTOR * self.mass * self.radius ** 2

    def with_(self, **kw) -> "Material":
        return replace(self, **kw)

    def as_dict(self) -> dict:
        return asdict(self)


WHEAT = Material()
PEA = Material(d_p=9.4e-3, mass=5.15e-4)


def contact_time(k_n: float, eta_n: float, m_eff: float) -> float:
    """Duration (s) of a linear spring-dashpot contact: pi / sqrt(k/m - (eta/2m)^2)."""
    w2 = k_n / m_eff - (eta_n / (2 * m_eff)) ** 2
    if w2 <= 0:
        return math.inf
    return math.pi / math.sqrt(w2)


def restitution(k_n: float, eta_n: float, m_eff: float) -> float:
    """Analytic restitution coefficient exp(-eta t_n / 2 m_eff) of the unclamped law."""
    return math.exp(-eta_n * contact_time(k_n, eta_n, m_eff) / (2 * m_eff))


def viscous_factor(x: float) -> float:
    """phi(x) = (1 - exp(-x)) / x: the share of gamma that the exponential integrator applies
    at x = BED lambda dt (1 at x -> 0, 1/x for large x)."""
    return 1.0 - 0.5 * x if x < 1e-6 else -math.expm1(-x) / x


def tangential_rate(gamma: float, m: float, rotation: bool, wall: bool) -> float:
    """Eigenvalue lambda (1/s) of the explicit viscous tangential term for one contact:
    gamma * (sum 1/m + sum R^2/I); 2 gamma/m (pair, no spin), 7 gamma/m (pair, spins),
    gamma/m and 3.5 gamma/m against an infinite-mass wall."""
    per_body = 1.0 / m + (1.0 / (INERTIA_FACTOR * m) if rotation else 0.0)
    return gamma * per_body * (1 if wall else 2)


def time_step_limits(mat: Material, stiffness_scale: float = 1.0) -> dict:
    """Analytic contact times and stability limits (s) for `mat`.

    Returns dict with t_n_pair, t_n_wall, e_pair, e_wall, dt_tangential_pair/wall
    (= 2 / (BED_FACTOR lambda), or 1 / (BED_FACTOR lambda) with 'predicted_all'),
    dt_limit (the largest step accepted without --unsafe) and dt_default.
    `stiffness_scale` multiplies k_n (e.g. bonds or a stiffer material study).
    """
    k = mat.k_n * stiffness_scale
    m = mat.mass
    t_pair, t_wall = contact_time(k, mat.eta_n, m / 2), contact_time(k, mat.eta_n, m)
    lam_pair = tangential_rate(mat.gamma_pp, m, mat.rotation, wall=False)
    lam_wall = tangential_rate(mat.gamma_pw, m, mat.rotation, wall=True)
    h_max = 1.0 if mat.velocity_estimate == "predicted_all" else 2.0  # explicit limit of lambda dt
    bed = BED_FACTOR[bool(mat.rotation)]
    dt_tp = h_max / (bed * lam_pair) if lam_pair > 0 else math.inf
    dt_tw = h_max / (bed * lam_wall) if lam_wall > 0 else math.inf
    if mat.exponential_friction:  # unconditionally stable: no tangential limit
        dt_tp = dt_tw = math.inf
    t_min = min(t_pair, t_wall)
    dt_limit = min(t_min / MIN_STEPS_PER_CONTACT, dt_tp, dt_tw)
    dt_default = min(t_min / STEPS_PER_CONTACT, SAFETY_TANGENTIAL * dt_tp, SAFETY_TANGENTIAL * dt_tw)
    return dict(t_n_pair=t_pair, t_n_wall=t_wall,
                e_pair=restitution(k, mat.eta_n, m / 2), e_wall=restitution(k, mat.eta_n, m),
                dt_tangential_pair=dt_tp, dt_tangential_wall=dt_tw,
                dt_limit=dt_limit, dt_default=dt_default, bed_factor=bed,
                safety_tangential=SAFETY_TANGENTIAL, steps_per_contact=STEPS_PER_CONTACT)


def choose_dt(mat: Material, dt: float | None, unsafe: bool = False,
              stiffness_scale: float = 1.0) -> tuple[float, dict]:
    """Return (dt, limits). None -> the default; a dt above the limit raises unless `unsafe`."""
    lim = time_step_limits(mat, stiffness_scale)
    if dt is None:
        return lim["dt_default"], lim
    if not dt > 0:
        raise SSFInputError(f"dt must be > 0 s; got {dt}")
    if dt > lim["dt_limit"] and not unsafe:
        why = []
        if dt > min(lim["t_n_pair"], lim["t_n_wall"]) / MIN_STEPS_PER_CONTACT:
            why.append(f"fewer than {MIN_STEPS_PER_CONTACT} steps per contact "
                       f"(t_n = {min(lim['t_n_pair'], lim['t_n_wall']):.3g} s)")
        if dt > min(lim["dt_tangential_pair"], lim["dt_tangential_wall"]):
            why.append("viscous tangential friction unstable (lambda dt above its explicit limit, "
                       f"2/lambda = {min(lim['dt_tangential_pair'], lim['dt_tangential_wall']):.3g} s)")
        raise SSFInputError(
            f"dt = {dt:.4g} s is above the stability limit {lim['dt_limit']:.4g} s: "
            + "; ".join(why) + f". Allowed range: 0 < dt <= {lim['dt_limit']:.4g} s "
            f"(default {lim['dt_default']:.4g} s), or pass --unsafe to run anyway.")
    return float(dt), lim
