"""The small reference bed of the two-phase model (tests and the `verify` work-precision case).

Contract: `small_bed(method, tol, aeration, ...) -> (sim, module)`: n wheat grains (default 100)
on a jittered hexagonal lattice at the bottom of a drum of radius about R (default 0.05 m; the
wall is put 0.2 mm from the outermost grain, so the rim grains conduct to it), frozen
(trajectory.FrozenSimulation, steps of `sample_s`), with a TwoPhaseModule on an M x M grid
(default 16) and the aeration schedule `aeration` ('HOURS:L_PER_MIN,...' of a 0.4 m drum).
The lattice gap is 0.04 d, so grains within 0.5 mm conduct (conduction.contact_gap_m); the rest
is the thesis' parameter set. `p_kw` / `gas_kw` override TwoPhaseParams / GasParams fields.
"""
import numpy as np

from ..modules.heat import HeatParams
from .params import Aeration, GasParams, GrowthParams, TwoPhaseParams

CONTACT_GAP_M = 0.5e-3


def small_bed(method: str = "qss", tol: float = 1e-4, aeration: str = "0:0.5", hours: tuple = (),
              growth: bool = True, n: int = 100, R: float = 0.05, M: int = 16, sample_s: float = 300.0,
              p_kw: dict | None = None, gas_kw: dict | None = None, seed: int = 0):
    from ..fill import hex_in_circle
    from ..motions import Rotation
    from ..trajectory import frozen_bed
    from ..walls import DrumMantle
    from .module import TwoPhaseModule
    x = hex_in_circle(R, n, 4.9e-3, rng=np.random.default_rng(seed))
    R = float(np.hypot(x[:, 0], x[:, 1]).max() + 0.5 * 4.9e-3 + 0.2e-3)   # the rim grains touch the wall
    gas = GasParams(M=M, aeration=Aeration.parse(aeration), **(gas_kw or {}))
    p = TwoPhaseParams(drum_radius_m=R, gas=gas, growth=GrowthParams() if growth else None, method=method,
                       tol=tol, snapshot_hours=hours, sample_s=sample_s,
                       conduction=HeatParams(contact_gap_m=CONTACT_GAP_M), **(p_kw or {}))
    m = TwoPhaseModule(p)
    sim = frozen_bed(x, [m], walls=[DrumMantle(R, Rotation((0.0, 0.0), 0.0))], time_step_s=sample_s)
    return sim, m
