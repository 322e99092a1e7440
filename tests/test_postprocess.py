"""Post-processing on a MOVING bed: scalar fields rerun on stored frames against the coupled run.

A small 2D drum (D 0.06 m, 60 grains) turning at 20 rpm for 6 s, heat (wall stepped 20 -> 40 C,
dt_h = 0.1 s) and sprayed water (dt_w = 1 s) coupled to the DEM, positions stored every 1 s.
Rerun on the stored frames (zero-order hold between them):
- water updates only at the frame times, on the same positions: identical to round-off;
- heat updates ten times per frame and sees the frame's contacts in between: the bed-mean rise
  stays close (contacts change, the wall input barely does) while individual grains differ (at
  this fast 20 rpm); a moving bed must make the per-grain error nonzero. The run is chaotic:
  ten runs that differ by round-off only (dt x (1 + 0, 1e-12, 2e-12, 1e-11, 1e-10), Verlet list
  repair on and off) gave a bed-mean error of 0.2-4.6 % of the rise and a per-grain RMS of
  25-36 %, so the bounds leave room above those.
"""
import math

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("ti_cpu")


def _model(cache):
    from ssf_taichi.drums import drum_model
    from ssf_taichi.material import WHEAT
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    from ssf_taichi.modules.history import StepT
    from ssf_taichi.modules.spray import SprayParams
    from ssf_taichi.modules.water import WaterModule, WaterParams
    from ssf_taichi.trajectory import TrajectoryRecorder
    b, (lo, hi) = drum_model(2, WHEAT, 0.06, 60, 20 * 2 * math.pi / 60, log=lambda s: None,
                             settle_time_s=0.3, cache_dir=cache)
    hp = HeatParams(wall=StepT(293.15, 313.15, 0.0), T_init_K=293.15, walls=("mantle",))
    wp = WaterParams(spray=SprayParams(rate_m3_s=2e-9, walls=("mantle",)), nopass_walls=("mantle",))
    for m in (HeatModule(hp), WaterModule(wp), TrajectoryRecorder(1.0)):
        b.add_module(m)
    return b.finalize(lo, hi), hp, wp


def test_replay_on_a_moving_bed(ssf_cache):
    from ssf_taichi.engine import Simulation
    from ssf_taichi.modules.heat import HeatModule
    from ssf_taichi.modules.water import WaterModule
    from ssf_taichi.trajectory import replay
    model, hp, wp = _model(ssf_cache)
    sim = Simulation(model)
    sim.run(6.0)
    heat, water, rec = model.modules
    traj = rec.trajectory()
    assert len(traj.times_s) == 7
    moved = np.linalg.norm(traj.x[-1] - traj.x[0], axis=1)
    assert np.median(moved) > 2 * model.material.d_p            # the bed really moved
    T_c, (va_c, vf_c) = heat.temperatures(), water.volumes()
    assert water.totals()["sprayed_m3"] > 0 and (va_c + vf_c).max() > 0
    h2, w2 = HeatModule(hp), WaterModule(wp)
    replay(model, traj, [h2, w2], duration_s=6.0)
    va_r, vf_r = w2.volumes()
    np.testing.assert_allclose(va_r, va_c, rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(vf_r, vf_c, rtol=1e-12, atol=1e-24)
    rise = T_c.mean() - hp.T_init_K
    T_r = h2.temperatures()
    assert rise > 0.01                                            # the wall heated the bed
    per_grain = np.sqrt(((T_r - T_c) ** 2).mean()) / rise
    mean_err = abs(T_r.mean() - T_c.mean()) / rise
    assert per_grain > 1e-4                                       # a moving bed: replay differs
    # bounds above the round-off spread of this chaotic case (module docstring): per grain
    # 0.25-0.36 of the rise at 20 rpm with 1 s frames, bed mean 0.002-0.046; the bed mean is
    # what post-processing is trusted for
    assert per_grain < 0.5 and mean_err < 0.08
