"""Streamed trajectories (trajectory.TrajectoryRecorder, io/trajectory_h5.py): in a run the
frames go to an HDF5 file as they are taken (chunked one frame per chunk, compressed), memory does
not grow; Trajectory.load reads it lazily (datasets, frame by frame), ReplaySimulation follows
it, the PEPT analysis reads it block by block with the same numbers as on whole arrays; old NPZ
files still load and replay.
"""
from __future__ import annotations

import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from ssf_taichi.analysis import pept  # noqa: E402
from ssf_taichi.trajectory import Trajectory, TrajectoryRecorder  # noqa: E402


class _Field:
    def __init__(self, a):
        self.a = a

    def to_numpy(self):
        return self.a


def _fake_sim(n, dim=3, seed=0):
    """What the recorder reads of a Simulation (x, v, radius, tag fields, n, ng, t, dt, and the
    slot -> id mapping, here the identity: grains never reordered)."""
    rng = np.random.default_rng(seed)
    return SimpleNamespace(n=n, ng=0, t=0.0, dt=1e-3, x=_Field(0.2 * rng.random((n, dim)) - 0.1),   # a 0.2 m box
                           v=_Field(rng.normal(0, 0.01, (n, dim))), radius=_Field(np.full(n, 2e-3)),
                           tag=_Field(np.arange(n) % 2), to_ids=lambda a: a,
                           grain_array=lambda f: f.to_numpy()[:n])


def test_20k_grains_stream_to_disk_not_memory(tmp_path):
    """20 000 grains, positions and velocities (float32) every 0.25 s: memory stays at about one
    frame while the file grows; the PEPT analysis of the file keeps its blocks bounded."""
    n, frames = 20_000, 120
    sim = _fake_sim(n)
    rec = TrajectoryRecorder(0.25, velocities=True, dtype=np.float32,
                             meta=dict(omega_rad_s=0.52, tracers=[0, 7], top_thickness_m=0.02))
    rec.initialize(sim)
    rec.bind_output(tmp_path)
    frame_bytes = n * 3 * 4 * 2
    sizes = []
    tracemalloc.start()
    for k in range(1, frames):
        sim.t = 0.25 * k
        sim.x.a = sim.x.a + 1e-4
        rec.update(sim, sim.t, 0.25)
        if k in (10, frames // 2):                         # flushed to disk frame by frame
            sizes.append((tmp_path / "trajectory.h5").stat().st_size)
    _cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert rec.nbytes() == 0 and rec.count == frames
    assert sizes[1] > 4 * sizes[0] > 4 * 10 * n * 3 * 4 * 0.5   # compressed, but growing with the frames
    assert peak < 6 * frame_bytes, peak                    # the run holds ~1 frame, not 120
    rec.plots(SimpleNamespace(dir=tmp_path))               # end of run: closes the file
    f = h5py.File(tmp_path / "trajectory.h5", "r")
    assert f["x"].chunks == (1, n, 3) and f["x"].compression == "gzip" and f["x"].dtype == np.float32
    f.close()
    tr = Trajectory.load(tmp_path / "trajectory.h5")
    assert isinstance(tr.x, h5py.Dataset) and tr.x.shape == (frames, n, 3) and tr.meta["tracers"] == [0, 7]
    assert tr.times_s[-1] == pytest.approx(0.25 * (frames - 1))
    tracemalloc.start()
    res = pept.analyse_blocks(tr, 0.52, [0, 7], 0.02, max_bytes=8 * 2 ** 20)
    _cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    total = frames * frame_bytes * 2                        # float64 x and v of every frame
    assert peak < 0.35 * total, (peak, total)
    assert res["summary"]["frames"] == frames and res["summary"]["samples"] == frames * n
    tr.close()


def _random_traj(F=40, N=60, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(F) * 0.25
    x = np.stack([rng.uniform(-0.05, 0.05, (F, N)), rng.uniform(-0.05, 0.05, (F, N)),
                  rng.uniform(0.0, 0.1, (F, N))], -1)
    x[:, 3, 2] = 0.05 + 0.02 * np.sin(2 * np.pi * t / 3.0)             # a tracer with a 3 s period
    v = rng.normal(0, 0.01, (F, N, 3))
    return Trajectory(t, x, np.full(N, 2e-3), v=v, tag=np.arange(N) % 2,
                      meta=dict(omega_rad_s=0.52, tracers=[3, 5], top_thickness_m=0.02))


def test_pept_block_analysis_equals_array_functions(tmp_path):
    tr = _random_traj()
    res = pept.analyse_blocks(tr, 0.52, [3, 5], 0.02, max_bytes=3 * 60 * 3 * 8 * 2)   # 3 frames a block
    t, x, v = tr.times_s, tr.x, tr.v
    ref = pept.summary(t, x, v, 0.52, [3, 5], 0.02)
    for k, val in ref.items():
        if isinstance(val, list):
            np.testing.assert_allclose(res["summary"][k], val, rtol=1e-12)
        elif isinstance(val, float):
            assert res["summary"][k] == pytest.approx(val, rel=1e-12, nan_ok=True), k
        else:
            assert res["summary"][k] == val, k
    assert ref["tracer_z_frequency_Hz"][0] == pytest.approx(1 / 3.0, rel=0.1)
    np.testing.assert_allclose(res["hist"][1], pept.speed_histogram(v)[1], rtol=1e-12)
    top = pept.top_region(x, 0.02)
    np.testing.assert_allclose(res["hist_top"][1], pept.speed_histogram(v[top])[1], rtol=1e-12)
    m = pept.radial_velocity_map(x, v)
    for k in ("rho_edges", "z_edges", "count", "v_rho", "v_z"):
        np.testing.assert_allclose(res["radial"][k], m[k], rtol=1e-10, atol=1e-15)
    occ = pept.occupancy(x, pept.CELL_M, x.reshape(-1, 3).min(0), x.reshape(-1, 3).max(0))
    np.testing.assert_allclose(res["occupancy"]["fraction"], occ["fraction"], rtol=1e-12)
    np.testing.assert_array_equal(res["tracer_x"], x[:, [3, 5]])
    # the report on a lazily loaded .h5 equals the report on an .npz of the same frames
    from ssf_taichi.io.pept_plots import pept_report
    a = pept_report(Trajectory.load(tr.save(tmp_path / "t.h5")), tmp_path / "a")
    b = pept_report(Trajectory.load(tr.save(tmp_path / "t.npz")), tmp_path / "b")
    assert a["speed_histogram_pct"] == pytest.approx(b["speed_histogram_pct"])
    assert a["mean_speed_mm_s"] == pytest.approx(b["mean_speed_mm_s"], rel=1e-12)
    assert (tmp_path / "a" / "plots" / "pept_radial_velocity.png").is_file()


def test_run_records_h5_replays_lazily_and_npz_still_loads(ti_cpu, tmp_path):
    from ssf_taichi.engine import Simulation
    from ssf_taichi.material import WHEAT
    from ssf_taichi.model import ModelBuilder
    from ssf_taichi.trajectory import ReplaySimulation
    from ssf_taichi.walls import Plane
    d = WHEAT.d_p
    x0 = np.stack([np.arange(8) * 1.1 * d, np.full(8, 1.5 * d)], 1)

    def sim_with(rec):
        b = ModelBuilder(2, WHEAT)
        b.add_grains(x0, tag=np.arange(8) % 2)
        b.add_wall(Plane((0.0, 0.0), (0.0, 1.0)))
        b.add_module(rec)
        return Simulation(b.finalize((-d, -d), (9 * d, 4 * d)))

    streamed = TrajectoryRecorder(0.002, velocities=True)
    sim = sim_with(streamed)
    streamed.bind_output(tmp_path / "run")                 # what the run driver does
    sim.advance(int(round(0.02 / sim.dt)))
    assert streamed.nbytes() == 0 and streamed.count == 11
    live = streamed.trajectory()                           # readable while the run goes
    assert isinstance(live.x, h5py.Dataset) and live.n_frames == 11
    streamed.plots(SimpleNamespace(dir=tmp_path / "run"))
    memory = TrajectoryRecorder(0.002, velocities=True)
    sim2 = sim_with(memory)
    sim2.advance(int(round(0.02 / sim2.dt)))
    ref = memory.trajectory()                              # same run, frames kept in memory
    assert memory.nbytes() > 0
    h5 = Trajectory.load(tmp_path / "run" / "trajectory.h5")
    np.testing.assert_array_equal(h5.times_s, ref.times_s)
    np.testing.assert_array_equal(h5.x[:], ref.x)
    np.testing.assert_array_equal(h5.v[:], ref.v)
    np.testing.assert_array_equal(h5.tag, ref.tag)
    assert not np.allclose(ref.x[0], ref.x[-1])            # the grains fell
    npz = Trajectory.load(ref.save(tmp_path / "old.npz"))  # an older run's file
    assert isinstance(npz.x, np.ndarray)
    np.testing.assert_array_equal(npz.x, ref.x)
    for tr in (h5, npz):
        rep = ReplaySimulation(sim.model, tr)
        k = 6
        rep.advance(int(round(tr.times_s[k] / rep.dt)))
        np.testing.assert_allclose(rep.state()["x"], ref.x[k], rtol=0, atol=1e-15)
    h5.close()


def test_resumed_run_continues_the_file_after_its_checkpoint_frames(tmp_path):
    """A recorder restored from a checkpoint (count = frames taken then, nothing in memory)
    keeps those frames of trajectory.h5 and drops the ones written after the checkpoint."""
    sim = _fake_sim(30, dim=2)
    rec = TrajectoryRecorder(0.1)
    rec.initialize(sim)
    rec.bind_output(tmp_path)
    for k in range(1, 6):
        sim.t = 0.1 * k
        rec.update(sim, sim.t, 0.1)
    rec.plots(SimpleNamespace(dir=tmp_path))             # 6 frames; say the checkpoint was at 4
    again = TrajectoryRecorder(0.1)
    again.initialize(sim)                                # a new Simulation records its first frame
    again.count, again.times, again.frames = 4, [], []   # ... then the checkpoint is restored
    again._next = 0.4
    again.bind_output(tmp_path)
    sim.t = 0.4
    again.update(sim, sim.t, 0.1)
    again.plots(SimpleNamespace(dir=tmp_path))
    tr = Trajectory.load(tmp_path / "trajectory.h5")
    np.testing.assert_allclose(tr.times_s, [0.0, 0.1, 0.2, 0.3, 0.4])
    tr.close()
    fresh = TrajectoryRecorder(0.1)                      # a new run into the same folder: replaced
    fresh.initialize(sim)
    fresh.bind_output(tmp_path)
    fresh.plots(SimpleNamespace(dir=tmp_path))
    assert Trajectory.load(tmp_path / "trajectory.h5").n_frames == 1
