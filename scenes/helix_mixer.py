"""helix_mixer: conical helical-blade mixer, thesis ch. 4 (Table 4.II, Figs. 4.3-4.11;
docs/model.md section 9).

The 1:3 scale vessel (cone 26.7 -> 106.7 mm radius over 200 mm, wall angle 21.8 deg) holds 960 g
of wheat grains (13248) or green peas (1864), filled on a lattice and settled (cached) with the
blade at rest, coloured in two horizontal (or vertical) layers; a helical ribbon (Eq. 4.3-4.5,
10 or 20 mm wide), the central axis and three side arms, all geometry particles, turn at `rpm`
and push the grains with normal forces only. The cone mantle overlap is Eq. 4.6; bottom and top
plates give a normal force in z and friction in x-y; `wall_friction=false` removes the wall
friction (Fig. 4.4).
`case=1..6` selects Table 4.II (1 wheat 5 rpm 10 mm, 2 wheat 1 rpm 10 mm, 3 wheat 5 rpm 20 mm,
4 wheat 1 rpm 20 mm, 5 peas 5 rpm 10 mm, 6 peas 5 rpm 20 mm) and overrides substrate, rpm and
blade; case=0 uses them as given.
Reports: entropy of mixing on cubic cells of 2 d_p vs blade rotations (Eq. 4.7, Fig. 4.10);
with `store_every` > 0 the positions and velocities (float32) every so many seconds go to
trajectory.h5 (streamed to disk as the run goes) and the PEPT-style analysis (speed histograms, radial velocity map, occupancy,
tracer traces and paths; summary results.pept) runs on them (rerun: `python -m ssf_taichi pept
RUN_DIR`). Views: `view=side` (vertical section through the axis, blade drawn) or `top`.
"""
import math

import numpy as np

from ssf_taichi import mixer
from ssf_taichi.constants import THESIS_N_MIXER
from ssf_taichi.errors import SSFInputError
from ssf_taichi.io.render import View
from ssf_taichi.material import PEA, WHEAT
from ssf_taichi.modules.base import PhysicsModule
from ssf_taichi.scene import Param, Setup
from ssf_taichi.trajectory import TrajectoryRecorder

NAME = "helix_mixer"
DESCRIPTION = "Conical helical-blade mixer (ch. 4, Table 4.II): entropy, PEPT-style flow analysis."
#: Table 4.II: case -> (substrate, rpm, blade width m)
CASES = {1: ("wheat", 5.0, 0.010), 2: ("wheat", 1.0, 0.010), 3: ("wheat", 5.0, 0.020),
         4: ("wheat", 1.0, 0.020), 5: ("pea", 5.0, 0.010), 6: ("pea", 5.0, 0.020)}
PARAMS = [
    Param("case", 1, "-", "Table 4.II case (1-6); 0 = substrate, rpm and blade as given", choices=(0, 1, 2, 3, 4, 5, 6)),
    Param("substrate", "wheat", "-", "grains (case 0)", choices=("wheat", "pea")),
    Param("rpm", 5.0, "rpm", "blade rotation rate (case 0)", lo=-60.0, hi=60.0),
    Param("blade", "small", "-", "blade width: small 10 mm, large 20 mm (case 0)", choices=("small", "large")),
    Param("blade_width", 0.0, "mm", "blade width; 0 = by `blade` (overrides the case)", lo=0.0, hi=80.0),
    Param("blade_particle_d", 4.9, "mm", "diameter of the blade, axis and arm particles", lo=0.5, hi=20.0),
    Param("blade_spacing", 1.225, "mm", "distance between neighbouring blade particles", lo=0.05, hi=50.0),
    Param("wall_friction", True, "-", "friction at the cone wall and the plates (Fig. 4.4: off makes the bed turn)"),
    Param("n_particles", 0, "-", "grains; 0 = the thesis' 960 g fill (13248 wheat / 1864 peas)", lo=0, hi=200000),
    Param("colouring", "horizontal", "-", "two colour layers", choices=("horizontal", "vertical")),
    Param("settle_time", 1.5, "s", "maximum settling time of the fill", lo=0.0, hi=20.0),
    Param("store_every", 0.25, "s", "store positions and velocities every so many s for the PEPT "
          "analysis (0 = off)", lo=0.0, hi=100.0),
    Param("tracers", 3, "-", "number of tracer grains for traces and frequencies (seeded choice)", lo=1, hi=100),
    Param("top_thickness", 20.0, "mm", "depth of the top region below the local bed surface", lo=1.0, hi=100.0),
    Param("view", "side", "-", "frames: vertical section through the axis, or top view", choices=("side", "top")),
]
DEFAULT_RUN = {"rotations": 12.0}
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"n_particles": 300, "settle_time": 0.3, "store_every": 0.01, "tracers": 2},
              "duration_s": 0.05}


class PeptAnalysis(PhysicsModule):
    """Runs the PEPT-style analysis on the run's stored trajectory at the end."""
    name = "pept"
    reorderable = True   # reads the recorder's trajectory only

    def __init__(self, recorder):
        self.recorder = recorder
        self._res = None

    def build(self, sim):
        pass

    def summary(self, sim) -> dict:
        from ssf_taichi.analysis import pept
        tr = self.recorder.trajectory()
        m = tr.meta
        return pept.analyse_blocks(tr, m["omega_rad_s"], m["tracers"], m["top_thickness_m"])["summary"]

    def plots(self, writer) -> None:
        from ssf_taichi.io.pept_plots import pept_report
        pept_report(self.recorder.trajectory(), writer.dir)


def build(p, ctx):
    case = p["case"]
    sub, rpm, width = (CASES[case] if case else
                       (p["substrate"], p["rpm"], {"small": 0.010, "large": 0.020}[p["blade"]]))
    if p["blade_width"]:
        width = p["blade_width"] * 1e-3
    mat = PEA if sub == "pea" else WHEAT
    if not p["wall_friction"]:
        mat = mat.with_(mu_pw=0.0, gamma_pw=0.0)
    d_b, spacing = p["blade_particle_d"] * 1e-3, p["blade_spacing"] * 1e-3
    if width < d_b:
        raise SSFInputError(f"blade_width = {width * 1e3:g} mm is below one blade particle "
                            f"(blade_particle_d = {d_b * 1e3:g} mm); allowed: blade_width >= {d_b * 1e3:g} mm")
    mixer.check_sheet(d_b, spacing, mat.d_p)
    n = p["n_particles"] or THESIS_N_MIXER[sub]
    omega = rpm * 2 * math.pi / 60
    b, (lo, hi), geo = mixer.mixer_model(mat, n, omega, width, d_b, spacing, p["colouring"], seed=ctx.seed,
                                         settle_time_s=p["settle_time"], log=ctx.log, dt=ctx.dt, unsafe=ctx.unsafe)
    rng = np.random.default_rng(ctx.seed + 1)
    tracers = sorted(rng.choice(n, size=min(p["tracers"], n), replace=False).tolist())
    if p["store_every"] > 0:
        rec = TrajectoryRecorder(p["store_every"], velocities=True, geometry=False, dtype=np.float32,
                                 meta=dict(omega_rad_s=omega, tracers=tracers, top_thickness_m=p["top_thickness"] * 1e-3,
                                           scene=NAME, case=case))
        b.add_module(rec)
        b.add_module(PeptAnalysis(rec))
    b.info["title"] = f"helix_mixer case {case}: {sub}, {rpm:g} rpm, blade {width * 1e3:g} mm"
    model = b.finalize(lo, hi, cell_capacity=mixer.cell_capacity(spacing, mat.d_p, d_b))
    if p["view"] == "side":
        view = View(3, lo, hi, width_px=480, mode="slab", y_section=0.0)
        project, overlay = None, None
    else:
        view = View(3, (lo[0], -hi[2], lo[1]), (hi[0], -lo[2], hi[1]), width_px=480, mode="spheres")
        project = lambda q: np.stack([q[..., 0], -q[..., 2], q[..., 1]], -1)  # noqa: E731 - look down z
        overlay = [("circle", 0.0, 0.0, mixer.R_MAX), ("circle", 0.0, 0.0, mixer.R_MIN)]
    cell = 2 * mat.d_p
    return Setup(model=model, view=view, omega=omega, project=project, overlay=overlay,
                 analysis={"entropy": {"cell_size": cell}},
                 parameters_si={"case": case, "substrate": sub, "omega_rad_s": omega, "blade_width_m": width,
                                "blade_particle_d_m": d_b, "blade_spacing_m": spacing, "n_particles": n,
                                "blade_particles": len(geo["blade"]), "axis_particles": len(geo["axis"]),
                                "arm_particles": len(geo["arms"]), "wall_friction": p["wall_friction"],
                                "tracers": tracers, "entropy_cell_m": cell,
                                "wall_angle_deg": math.degrees(mixer.WALL_ANGLE)})
