"""bonds2d: a 2D drum bed held together by hyphal bonds, broken up by mixing (thesis ch. 6,
Figs. 6.8-6.9; docs/model.md section 7).

Protocol of the thesis: the drum2d bed (D 0.3 m, fill 0.33, N 1137 wheat grains, settled and
cached) is first mixed without bonds for `premix_rotations` at `rpm` (cached: every strength of
a sweep starts from the same bed); then bonds are created between every grain pair whose
surface gap is <= `bond_gap` (thesis: 3077 bonds), and the drum turns at `rpm` (thesis 1 rpm)
for the run (default five rotations). A bond attracts its grains with a force growing linearly
with the gap, 0 at contact and its tensile strength at `bond_gap`, and breaks for good beyond;
strengths ~ Normal(`strength`, `strength_sd` x `strength`).
Baffles (the thesis suggests comparing designs for breaking aggregates): four straight plates
as in drum2d; the drum continues from the premix's angle only in whole quarter turns, so with
baffles `premix_rotations` must be a multiple of 0.25.
Reports: metrics bonds_alive, bonds_frac_single/_small/_large/_aggregated, bonds_largest;
plots/aggregates.png (Fig. 6.9a) and bonds_alive.png; frames coloured by aggregate class (single
blue, small amber, large red, Fig. 6.8) with the live bonds drawn; summary results.bonds with
the bonds created and the final fractions. The strength sweep of Fig. 6.9b is
`benchmarks/bond_strength_study.py`.
"""
import math

from ssf_taichi.drums import drum_model, particle_count_2d
from ssf_taichi.errors import SSFInputError
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.modules.bonds import CLASS_RGB, BondModule, BondParams
from ssf_taichi.scene import Param, Setup
from ssf_taichi.settle import premix

NAME = "bonds2d"
DESCRIPTION = "2D drum with hyphal bonds: aggregate break-up by mixing (ch. 6, Figs. 6.8-6.9)."
PARAMS = [
    Param("strength", 18.9, "mN", "mean tensile strength of a bond (thesis 9.4, 18.9, 37.8; range 10-65)",
          lo=1e-6, hi=1e4),
    Param("strength_sd", 0.1, "-", "standard deviation of the strengths as a fraction of the mean", lo=0.0, hi=1.0),
    Param("bond_gap", 1.0, "mm", "surface gap up to which bonds form and beyond which they break "
          "(thesis 1 mm; at most one grain diameter)", lo=0.0, hi=100.0),
    Param("rpm", 1.0, "rpm", "rotation speed of the premix and of the mixing run (thesis 1)", lo=-20.0, hi=20.0),
    Param("premix_rotations", 0.5, "rot", "mixing without bonds before the bonds form", lo=0.0, hi=20.0),
    Param("diameter", 0.3, "m", "drum diameter", lo=0.03, hi=3.0),
    Param("fill", 0.33, "-", "fill level", lo=0.01, hi=0.9),
    Param("n_particles", 0, "-", "number of grains; 0 = thesis count (1137 at 0.3 m, 0.33)", lo=0, hi=200000),
    Param("baffles", "none", "-", "four straight baffles", choices=("none", "small", "large")),
    Param("baffle_length", 0.0, "m", "baffle length; 0 = 0.05 (small) / 0.10 (large)", lo=0.0, hi=1.5),
    Param("settle_time", 1.0, "s", "maximum settling time of the fill", lo=0.0, hi=20.0),
    Param("draw_bonds", True, "-", "draw the live bonds in the frames"),
]
DEFAULT_RUN = {"rotations": 5.0}
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"n_particles": 120, "diameter": 0.15, "settle_time": 0.2, "premix_rotations": 0.01,
                      "rpm": 5.0}, "duration_s": 0.05}


def build(p, ctx):
    D, eps = p["diameter"], p["fill"]
    R = D / 2
    n = p["n_particles"] or particle_count_2d(D, eps, WHEAT.d_p)
    omega = p["rpm"] * 2 * math.pi / 60
    blen = p["baffle_length"] or {"none": 0.0, "small": 0.05, "large": 0.10}[p["baffles"]]
    if blen >= R:
        raise SSFInputError(f"baffle_length = {blen} m must be < drum radius {R} m")
    if not p["bond_gap"] * 1e-3 <= WHEAT.d_p:
        raise SSFInputError(f"scene parameter bond_gap = {p['bond_gap']} mm is above one grain diameter; "
                            f"allowed: 0 < bond_gap <= {WHEAT.d_p * 1e3:g} mm")
    pre = p["premix_rotations"]
    if p["baffles"] != "none" and abs(pre * 4 - round(pre * 4)) > 1e-9:
        raise SSFInputError(f"premix_rotations = {pre} with baffles: allowed: a multiple of 0.25 "
                            "(the mixing run starts with the baffles where the premix left them)")
    bonds = BondParams(mean_strength_N=p["strength"] * 1e-3, sd_fraction=p["strength_sd"],
                       gap_m=p["bond_gap"] * 1e-3, seed=ctx.seed)
    kw = dict(baffle=p["baffles"], baffle_height=blen, seed=ctx.seed, log=ctx.log, dt=ctx.dt,
              unsafe=ctx.unsafe)
    b, (lo, hi) = drum_model(2, WHEAT, D, n, omega, settle_time_s=p["settle_time"], **kw)
    initial = None
    if pre > 0 and omega:
        initial = premix(b.finalize(lo, hi), pre * 2 * math.pi / abs(omega), dt=ctx.dt, log=ctx.log,
                         unsafe=ctx.unsafe)
        b, _box = drum_model(2, WHEAT, D, n, omega, initial=initial, **kw)
    module = BondModule(bonds)
    b.add_module(module)
    b.info["title"] = f"bonds2d {p['strength']:g} mN"
    model = b.finalize(lo, hi)
    return Setup(model=model, view=View(2, lo, hi, width_px=480), omega=omega or None,
                 color=("bonds", "aggregate_class", CLASS_RGB),
                 lines=module.segments if p["draw_bonds"] else None,
                 parameters_si={"diameter_m": D, "fill": eps, "omega_rad_s": omega, "n_particles": model.n_grains,
                                "mean_strength_N": bonds.mean_strength_N, "strength_sd_N": bonds.sd_fraction * bonds.mean_strength_N,
                                "bond_gap_m": bonds.gap_m, "premix_s": pre * 2 * math.pi / abs(omega) if omega else 0.0,
                                "baffle_length_m": blen})
