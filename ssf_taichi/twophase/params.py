"""Parameters of the two-phase growth model, SI units (thesis ch. 7 nomenclature table;
docs/model.md section 8, where every Decision below is argued).

Contract: frozen dataclasses, validated on construction (SSFInputError naming the parameter,
its value and the allowed range; NaN is refused everywhere):
  `Aeration(times_s, rates_m3_s)`  piecewise-constant aeration of the whole drum: rates_m3_s[k]
      from times_s[k] on (times_s[0] = 0). `Aeration.parse("0:6,30:15")` reads hours:L/min.
  `GrowthParams`  Ratkowsky mu_max and maintenance (Eqs. 10, 12), logistic growth (11), yields
      (13-16); numpy `mu_max(T_K)`, `maintenance(T_K)` (1/s) and `logistic(t_s, mu, X0)` (kg,
      the closed-form solution at constant temperature).
  `GasParams`  the gas grid and the air: grid size M, porosity, air properties, heat and mass
      transfer (Eq. 6), inlet air, inlet position, pressure solver, drum length (slab scaling).
  `TwoPhaseParams`  the grains (heat capacities, initial composition), wall, conduction law
      (the heat module's HeatParams: alpha(T), alpha_wall, contact gap), the integrator.
Decisions (docs/model.md section 8): M = 32 for the 0.3 m drum (3-5 grains per cell, as the
thesis reports), scaled with the diameter at other sizes; the slab is one grain thick (Eq. 4c),
so drum-level aeration and O2 uptake scale by L/d_p; inlet air 25 degC saturated (the
humidifier's water temperature); mu_max = m_o = 0 outside (T_min, T_max); evaporation cools
the grain (the printed Eq. 7 has a + sign; Eq. 9 and physics need -).
"""
import math
from dataclasses import asdict, dataclass, field

from ..errors import SSFInputError
from ..modules.heat import HeatParams
from ..modules.history import ZERO_C_K

R_GAS = 8.314          # J/(mol K)
P_ATM = 1.01325e5      # Pa, total pressure P_t
MW_AIR = 29e-3         # kg/mol
MW_O2 = 32e-3
MW_STARCH = 30e-3      # kg/Cmol
MW_WATER = 18e-3
MW_BIOMASS = 24.42e-3  # kg/Cmol
ANTOINE_RANGE_K = (273.0, 333.0)   # validity of Eq. 5b


def psat_Pa(T_K):
    """Saturation vapour pressure (Pa) at T_K (K), Antoine Eq. 5b (valid 273-333 K)."""
    import numpy as np
    return np.exp(23.59 - 4045.0 / (np.asarray(T_K, float) - 37.70))


def vapour_conc(T_K, rh=1.0):
    """Water vapour concentration (kg/m^3) of air at T_K (K) and relative humidity rh."""
    return rh * psat_Pa(T_K) * MW_WATER / (R_GAS * T_K)


def _check(obj, name, lo=None, hi=None, lo_open=False):
    v = getattr(obj, name)
    ok = isinstance(v, (int, float)) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v <= hi
    if not ok:
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise SSFInputError(f"{type(obj).__name__}.{name} = {v!r} is not allowed; allowed: a finite "
                            f"number in {'(' if lo_open else '['}{lo_s}, {hi_s}]")


@dataclass(frozen=True)
class Aeration:
    """Aeration of the whole drum (m^3/s): rates_m3_s[k] from times_s[k] (s) on."""
    times_s: tuple = (0.0,)
    rates_m3_s: tuple = (1e-4,)

    def __post_init__(self):
        t, q = tuple(map(float, self.times_s)), tuple(map(float, self.rates_m3_s))
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "rates_m3_s", q)
        if not t or len(t) != len(q):
            raise SSFInputError(f"aeration needs as many times as rates; got {len(t)} and {len(q)}")
        if t[0] != 0.0 or any(not (b > a) for a, b in zip(t, t[1:])) or not all(map(math.isfinite, t)):
            raise SSFInputError(f"aeration times {t} s must start at 0 and increase; allowed: 0 = t0 < t1 < ...")
        bad = [r for r in q if not (math.isfinite(r) and r >= 0)]
        if bad:
            raise SSFInputError(f"aeration rate {bad[0]!r} m^3/s is not allowed; allowed: a finite rate >= 0")

    @staticmethod
    def parse(text: str) -> "Aeration":
        """'0:6,30:15' = 6 L/min from 0 h, 15 L/min from 30 h (a single '6' = constant)."""
        times, rates = [], []
        try:
            for item in str(text).replace(";", ",").split(","):
                item = item.strip()
                if not item:
                    continue
                h, lpm = item.split(":") if ":" in item else ("0", item)
                times.append(float(h) * 3600.0)
                rates.append(float(lpm) / 60e3)
        except ValueError:
            raise SSFInputError(f"aeration = {text!r} cannot be read; allowed: 'HOURS:L_PER_MIN,...', "
                                "e.g. '0:6,30:15'") from None
        return Aeration(tuple(times), tuple(rates))

    def rate(self, t_s: float) -> float:
        k = max(i for i, t0 in enumerate(self.times_s) if t0 <= t_s + 1e-9)
        return self.rates_m3_s[k]

    def breakpoints(self, t0: float, t1: float) -> list:
        """Change times strictly inside (t0, t1)."""
        return [t for t in self.times_s if t0 < t < t1]

    def describe(self) -> dict:
        return dict(times_h=[t / 3600 for t in self.times_s], rates_L_min=[q * 60e3 for q in self.rates_m3_s])


@dataclass(frozen=True)
class GrowthParams:
    """A. oryzae on wheat (thesis ch. 7, Eqs. 10-16; Hoogschagen et al., Nagel et al.).
    b1, b2, a1, a2: Ratkowsky fit parameters (-); T_min_K, T_max_K: K; X0_kg, X_max_kg: initial
    and maximum biomass per grain (kg DM); X_wx: water in biomass (kg/kg DM); Y_hyd kg/Cmol;
    Y_so Cmol S/mol O2; Y_wo mol W/mol O2; Y_xo Cmol X/mol O2; dH_o J/kg O2."""
    b1: float = 0.1355
    b2: float = 0.0386
    a1: float = 0.0889
    a2: float = 0.0188
    T_min_K: float = 286.02
    T_max_K: float = 321.94
    X0_kg: float = 1.32e-7
    X_max_kg: float = 1.845e-5
    X_wx: float = 2.0
    Y_hyd: float = 0.003
    Y_so: float = 1.46
    Y_wo: float = 1.22
    Y_xo: float = 1.16
    dH_o_J_kg: float = 1.4375e7

    def __post_init__(self):
        for n in ("b1", "b2", "a1", "a2", "X_wx", "Y_hyd", "Y_so", "Y_wo", "dH_o_J_kg"):
            _check(self, n, lo=0.0)
        _check(self, "Y_xo", lo=0.0, lo_open=True)
        _check(self, "T_min_K", lo=0.0, lo_open=True)
        _check(self, "T_max_K", lo=self.T_min_K, lo_open=True)
        _check(self, "X0_kg", lo=0.0)
        _check(self, "X_max_kg", lo=self.X0_kg, lo_open=True)

    def _ratkowsky(self, T_K, b, c):
        import numpy as np
        T = np.asarray(T_K, float)
        inside = (T > self.T_min_K) & (T < self.T_max_K)
        v = (b * (T - self.T_min_K) * (1.0 - np.exp(c * (T - self.T_max_K)))) ** 2 / 86400.0
        return np.where(inside, v, 0.0)

    def mu_max(self, T_K):
        """Maximum specific growth rate (1/s), Eq. 10; 0 outside (T_min, T_max)."""
        return self._ratkowsky(T_K, self.b1, self.b2)

    def maintenance(self, T_K):
        """Maintenance oxygen (kg O2 per kg biomass per s), Eq. 12; 0 outside (T_min, T_max)."""
        return self._ratkowsky(T_K, self.a1, self.a2)

    def logistic(self, t_s, mu, X0=None):
        """Closed-form biomass (kg) of dX/dt = mu X (1 - X/X_max) from X0 at constant mu (1/s)."""
        import numpy as np
        X0 = self.X0_kg if X0 is None else X0
        return self.X_max_kg / (1.0 + (self.X_max_kg / X0 - 1.0) * np.exp(-mu * np.asarray(t_s, float)))

    @property
    def o2_per_biomass(self) -> float:
        """kg O2 per kg biomass grown (Eq. 13, growth part)."""
        return MW_O2 / (self.Y_xo * MW_BIOMASS)

    @property
    def water_per_o2(self) -> float:
        """kg extracellular water produced per kg O2 consumed (Eq. 15; negative = consumed)."""
        return (self.Y_wo * MW_WATER - self.X_wx * self.Y_xo * MW_BIOMASS - self.Y_hyd * self.Y_so) / MW_O2

    @property
    def substrate_per_o2(self) -> float:
        """kg dry substrate used per kg O2 consumed (Eq. 16, positive)."""
        return self.Y_so * MW_STARCH / MW_O2


@dataclass(frozen=True)
class GasParams:
    """Gas grid and air. M: cells across the drum diameter; porosity (-); rho_air kg/m^3;
    cp_air, cp_vap J/(kg K); h_W_m2K: grain-gas heat transfer; k_ref_m_s: mass transfer at the
    superficial velocity v_ref_m_s (Eq. 6); k_scaling: 'local' (k from each cell's superficial
    velocity), 'mean' (the bed-mean velocity, the thesis' v2) or 'none' (k_ref); aeration:
    Aeration (whole drum); T_in_K, rh_in: inlet air; inlet_xz_m: pipe position (m, drum frame;
    None = centroid of the bed); inlet_cells: 1 (the cell there) or a k x k block (k = 1, 2, 3);
    solver: 'amg', 'direct' or 'jacobi' (darcy.py), solver_tol: true relative residual;
    drum_length_m: L, the slab (one grain thick) stands for L / d_p slabs."""
    M: int = 32
    porosity: float = 0.44
    rho_air: float = 1.14
    cp_air: float = 1005.0
    cp_vap: float = 1857.0
    h_W_m2K: float = 40.0
    k_ref_m_s: float = 0.00492
    v_ref_m_s: float = 0.04
    k_scaling: str = "local"
    aeration: Aeration = field(default_factory=Aeration)
    T_in_K: float = 25.0 + ZERO_C_K
    rh_in: float = 1.0
    inlet_xz_m: tuple | None = None
    inlet_cells: int = 1
    solver: str = "direct"
    solver_tol: float = 1e-10
    drum_length_m: float = 0.4

    def __post_init__(self):
        if not (isinstance(self.M, int) and 4 <= self.M <= 1024):
            raise SSFInputError(f"gas grid M = {self.M!r} is not allowed; allowed: an integer in [4, 1024]")
        _check(self, "porosity", lo=0.0, hi=1.0, lo_open=True)
        for n in ("rho_air", "cp_air", "v_ref_m_s", "drum_length_m"):
            _check(self, n, lo=0.0, lo_open=True)
        for n in ("cp_vap", "h_W_m2K", "k_ref_m_s"):
            _check(self, n, lo=0.0)
        _check(self, "T_in_K", lo=ANTOINE_RANGE_K[0], hi=ANTOINE_RANGE_K[1])
        _check(self, "rh_in", lo=0.0, hi=1.0)
        _check(self, "solver_tol", lo=0.0, hi=0.1, lo_open=True)
        if self.k_scaling not in ("local", "mean", "none"):
            raise SSFInputError(f"k_scaling = {self.k_scaling!r}; allowed: local, mean, none")
        if self.solver not in ("amg", "direct", "jacobi"):
            raise SSFInputError(f"gas solver = {self.solver!r}; allowed: amg, direct, jacobi")
        if self.inlet_cells not in (1, 2, 3):
            raise SSFInputError(f"inlet_cells = {self.inlet_cells!r}; allowed: 1, 2 or 3 (a k x k block)")
        if self.inlet_xz_m is not None and (len(self.inlet_xz_m) != 2 or
                                            not all(math.isfinite(float(c)) for c in self.inlet_xz_m)):
            raise SSFInputError(f"inlet position {self.inlet_xz_m!r} must be two finite coordinates (m)")

    @property
    def C_in(self) -> float:
        """Vapour concentration of the inlet air (kg/m^3)."""
        return float(vapour_conc(self.T_in_K, self.rh_in))

    @property
    def cp_gas(self) -> float:
        """Humid-air heat capacity (J/(kg K)), Eq. 4b at the inlet humidity, held constant (the
        thesis neglects changes of specific heat and density in the gas energy balance)."""
        return self.cp_air + self.C_in / self.rho_air * self.cp_vap

    def describe(self) -> dict:
        d = asdict(self)
        d["aeration"] = self.aeration.describe()
        return d


@dataclass(frozen=True)
class TwoPhaseParams:
    """The grains and the run. a_p_m2: grain outer surface; cp_s, cp_w J/(kg K); dH_v_J_kg;
    C_s0_kg, X_w0_kg: initial dry substrate and extracellular water per grain; T_init_K: bed;
    T_wall_K: drum wall (the cabinet); conduction: HeatParams (alpha(T) law Eq. 8, alpha_wall,
    contact gap); gas: GasParams or None (no gas phase: no grid is allocated); growth:
    GrowthParams or None (no biomass field). Integrator: method 'qss' (quasi-steady gas, the
    default) or 'explicit' (the thesis' explicit midpoint RK2 on every variable); tol: local
    error per step relative to the scales (1 K; C_s0; X_w0; X_max; the inlet vapour);
    dt_init_s (thesis 1e-3 s), dt_max_s; sample_s: interval between module updates (s).
    wall_exchange: conduction from the mantle; isothermal: grain temperatures held (the thesis'
    optimum-temperature run); snapshot_hours: when maps are stored (maps.png); maps_every_h: the
    interval of the maps movie (0: none); sensors: ((name, (x, z)), ...)
    m, a sensor reads the mean of the grains within one diameter.
    drum_radius_m, centre: the drum (m, the mantle's frame)."""
    drum_radius_m: float = 0.15
    a_p_m2: float = 7.5e-5
    cp_s: float = 2300.0
    cp_w: float = 4184.0
    dH_v_J_kg: float = 2.5e6
    C_s0_kg: float = 4e-5
    X_w0_kg: float = 3.2e-5
    T_init_K: float = 34.0 + ZERO_C_K
    T_wall_K: float = 34.0 + ZERO_C_K
    conduction: HeatParams = field(default_factory=HeatParams)
    gas: GasParams | None = field(default_factory=GasParams)
    growth: GrowthParams | None = field(default_factory=GrowthParams)
    method: str = "qss"
    tol: float = 1e-3
    dt_init_s: float = 1e-3
    dt_max_s: float = 120.0
    sample_s: float = 600.0
    wall_exchange: bool = True
    isothermal: bool = False        # grains held at their temperature (the thesis' optimum run)
    snapshot_hours: tuple = ()
    maps_every_h: float = 0.0
    sensors: tuple = ()

    def __post_init__(self):
        _check(self, "drum_radius_m", lo=0.0, lo_open=True)
        for n in ("a_p_m2", "cp_s", "cp_w", "C_s0_kg", "dt_init_s", "dt_max_s", "sample_s", "tol"):
            _check(self, n, lo=0.0, lo_open=True)
        for n in ("dH_v_J_kg", "X_w0_kg", "maps_every_h"):
            _check(self, n, lo=0.0)
        for n in ("T_init_K", "T_wall_K"):
            _check(self, n, lo=ANTOINE_RANGE_K[0], hi=ANTOINE_RANGE_K[1])
        if self.method not in ("qss", "explicit"):
            raise SSFInputError(f"two-phase method = {self.method!r}; allowed: qss, explicit")
        if self.tol >= 1.0:
            raise SSFInputError(f"two-phase tol = {self.tol} is not allowed; allowed: 0 < tol < 1")

    @property
    def conduction_capacity(self) -> float:
        """J/K multiplying alpha in Eq. 8: (C_s0 cp_s + X_w0 cp_w)."""
        return self.C_s0_kg * self.cp_s + self.X_w0_kg * self.cp_w

    def describe(self) -> dict:
        d = asdict(self)
        d["conduction"] = self.conduction.describe()
        d["gas"] = self.gas.describe() if self.gas is not None else None
        return d
