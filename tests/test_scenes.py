"""Every scene runs a few frames headless and writes every file of the output contract.

Each scene file carries a SMOKE_TEST dict (small overrides and a duration); a scene without
one fails here, so new scenes cannot skip the smoke test.
"""
import json

import numpy as np
import pytest

from ssf_taichi.scene import available_scenes, load_scene

SCENES = sorted(available_scenes())
REQUIRED_SUMMARY = ["scene", "parameters", "arch", "precision", "particles", "steps", "dt_s",
                    "wall_time_s", "particle_steps_per_s", "seed", "versions", "results"]
REQUIRED_METRICS = ["time_s", "rotations", "entropy", "kinetic_energy_J", "max_overlap_rel"]


@pytest.mark.parametrize("name", SCENES)
def test_scene_smoke(name, tmp_path, monkeypatch):
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    from ssf_taichi.run import run_scene
    scene = load_scene(name)
    smoke = getattr(scene, "SMOKE_TEST", None)
    assert smoke is not None, f"scene {name} has no SMOKE_TEST"
    out = tmp_path / "run"
    summ = run_scene(name, dict(smoke.get("set", {})), duration_s=smoke["duration_s"], out_dir=out,
                     frames=3, movie="gif", progress=False, log=lambda s: None)
    assert summ["status"] == "completed"
    for f in ["frames/frame_00000.png", "frames/frame_00002.png", "movie.gif", "metrics.csv",
              "summary.json"]:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert list((out / "plots").glob("*.png")) or scene.NAME == "box", "no plots written"
    data = json.loads((out / "summary.json").read_text())
    for k in REQUIRED_SUMMARY:
        assert k in data, k
    assert data["steps"] > 0 and data["particles"] > 0
    assert data["particle_steps_per_s"] > 0
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    for c in REQUIRED_METRICS:
        assert c in header, c
    rows = np.genfromtxt(out / "metrics.csv", delimiter=",", names=True)
    assert np.all(np.diff(rows["time_s"]) > 0)
    assert np.isfinite(rows["kinetic_energy_J"]).all()


def test_box_from_particle_file(tmp_path, monkeypatch):
    """box starts from a CSV particle file (x, y, z, radius, vz) instead of pouring."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    from ssf_taichi.run import run_scene
    g = np.arange(4) * 0.006 - 0.009
    X, Y = np.meshgrid(g, g)
    n = X.size
    rows = np.column_stack([X.ravel(), Y.ravel(), np.full(n, 0.01), np.full(n, 0.00245),
                            np.zeros(n), np.zeros(n), np.full(n, -0.1)])
    f = tmp_path / "grains.csv"
    np.savetxt(f, rows, delimiter=",", header="x,y,z,radius,vx,vy,vz", comments="")
    summ = run_scene("box", {"init_file": str(f)}, duration_s=0.01, out_dir=tmp_path / "run",
                     frames=0, movie="none", progress=False, log=lambda s: None)
    assert summ["particles"] == n
    assert summ["status"] == "completed"


def test_unexpected_error_is_recorded_as_failed(tmp_path, monkeypatch):
    """A non-simulation exception mid-run (a bug, a backend failure) keeps the outputs written so
    far and leaves summary.json saying 'failed', never 'completed'."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    from ssf_taichi import analysis_run
    from ssf_taichi.run import run_scene
    calls = {"n": 0}
    orig = analysis_run.RunAnalysis.sample

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("backend went away")
        return orig(self)

    monkeypatch.setattr(analysis_run.RunAnalysis, "sample", flaky)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="backend went away"):
        run_scene("drum2d", {"n_particles": 60, "diameter": 0.12, "settle_time": 0.05},
                  duration_s=0.01, out_dir=out, frames=0, movie="none", progress=False,
                  log=lambda s: None)
    data = json.loads((out / "summary.json").read_text())
    assert data["status"] == "failed" and "backend went away" in data["error"]
    assert (out / "metrics.csv").read_text().count("\n") == 3  # header + the two samples taken
