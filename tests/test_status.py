"""`python -m ssf_taichi status`: where runs stand, read from their folders (status.py).

Synthetic run folders (summary.json, metrics.csv, a checkpoint file's age) with known figures:
the simulated time reached is the later of the last metrics row and the checkpoint, the rate is
taken since the last resume where the checkpoint is newer than it (else over the whole run),
the ETA is the rest at that rate; a sweep folder or a folder of them lists every run below it;
a path without any run folder is refused with exit status 2.
"""
import json
import os
import time

import pytest

from ssf_taichi.cli import main
from ssf_taichi.errors import SSFInputError
from ssf_taichi.status import folder_status, run_status


def _run(folder, status, duration=150.0, rotations=5.0, ck=None, rows=(), resumed=None, **extra):
    folder.mkdir(parents=True)
    s = dict(scene="drum3d", status=status, duration_s=duration, rotations=rotations, **extra)
    if ck is not None:
        s["checkpoint"] = dict(file="checkpoint.npz", **ck)
        (folder / "checkpoint.npz").write_bytes(b"x")
        old = time.time() - 600.0
        os.utime(folder / "checkpoint.npz", (old, old))
    if resumed is not None:
        s["resumed"] = resumed
    (folder / "summary.json").write_text(json.dumps(s))
    (folder / "metrics.csv").write_text("time_s,rotations\n" + "".join(f"{t},{t / 30}\n" for t in rows))
    return folder


def test_running_run_rate_since_last_resume_and_eta(tmp_path):
    # 60 s reached at the checkpoint after 4000 s of DEM; resumed at 30 s after 1000 s: this
    # session's rate is 30 s / 3000 s, not 60 / 4000; the metrics row at 61.5 s is newer
    f = _run(tmp_path / "r", "running", ck=dict(step=1, time_s=60.0, wall_time_s=4000.0), rows=(0.0, 30.0, 61.5),
             resumed=[dict(from_step=1, from_time_s=30.0, from_wall_time_s=1000.0)])
    r = run_status(f)
    assert r["simulated_s"] == 61.5 and r["rotations_done"] == pytest.approx(61.5 / 30)
    assert r["rate"] == pytest.approx(30.0 / 3000.0)
    assert r["eta_s"] == pytest.approx((150.0 - 61.5) / 0.01)
    assert r["fraction"] == pytest.approx(61.5 / 150) and r["dem_wall_s"] == 4000.0
    assert 590 < r["checkpoint_age_s"] < 700
    # a resume without its wall time (older runs): the whole run's rate
    g = _run(tmp_path / "g", "running", ck=dict(step=1, time_s=60.0, wall_time_s=4000.0), rows=(60.0,),
             resumed=[dict(from_step=1, from_time_s=30.0)])
    assert run_status(g)["rate"] == pytest.approx(60.0 / 4000.0)


def test_completed_and_failed_runs(tmp_path):
    c = _run(tmp_path / "c", "completed", duration=2.0, rotations=None, rows=(0.0, 2.0),
             simulated_time_s=2.0, wall_time_s=8.0)
    r = run_status(c)
    assert r["eta_s"] is None and r["fraction"] == 1.0 and r["rate"] == pytest.approx(0.25)
    e = _run(tmp_path / "e", "completed", duration=30.0, rows=(0.0, 9.0), simulated_time_s=9.0,
             wall_time_s=3.0, stopped_early=True)
    assert run_status(e)["fraction"] == 1.0 and run_status(e)["rotations_done"] == pytest.approx(1.5)
    fl = _run(tmp_path / "f", "failed", rows=(0.0,), error="a particle left the domain")
    assert run_status(fl)["error"] == "a particle left the domain"
    # a summary written before the run's length was known (refused at build): no crash
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "summary.json").write_text(json.dumps(dict(scene="box", status="failed", error="x")))
    from ssf_taichi.status import format_rows
    assert "box failed: x, 0 / - s, DEM -" in format_rows([run_status(bare)])


def test_status_of_a_folder_of_sweeps_and_the_cli(tmp_path, capsys):
    root = tmp_path / "validate"
    _run(root / "none" / "runs" / "baffles=none_seed0", "running",
         ck=dict(step=1, time_s=30.0, wall_time_s=1800.0), rows=(0.0, 30.0))
    _run(root / "straight" / "runs" / "baffles=straight_seed0", "completed", rows=(150.0,),
         simulated_time_s=150.0, wall_time_s=7200.0)
    _run(root / "straight" / "runs" / "baffles=straight_seed0.previous", "failed")   # set aside: not listed
    rows = folder_status(root)
    assert [r["status"] for r in rows] == ["running", "completed"]
    assert main(["status", str(root)]) == 0
    out = capsys.readouterr().out
    assert "none/runs/baffles=none_seed0: drum3d running, 1.00 / 5 rotations, DEM 30.0 min" in out, out
    assert "60 s simulated per wall hour, ETA 2.0 h at that rate, checkpoint 10.0 min old" in out, out
    assert "2 runs: 1 completed, 1 running" in out
    assert main(["status", str(root), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 2
    # a sweep's wall-time limit left a run unstarted: listed from its sweep.csv, without a folder
    (root / "straight" / "sweep.csv").write_text("run,baffles,seed,status\n"
                                                 "baffles=straight_seed0,straight,0,completed\n"
                                                 "baffles=straight_seed1,straight,1,not started\n")
    (root / "straight" / "sweep.json").write_text(json.dumps(dict(scene="drum3d")))
    rows = folder_status(root)
    assert [r["status"] for r in rows] == ["running", "completed", "not started"]
    assert main(["status", str(root)]) == 0
    out = capsys.readouterr().out
    assert "straight/runs/baffles=straight_seed1: drum3d not started (left by the sweep's --max-hours" in out, out
    assert "3 runs: 1 completed, 1 not started, 1 running" in out, out
    (tmp_path / "empty" / "a" / "b" / "c").mkdir(parents=True)
    _run(tmp_path / "empty" / "a" / "b" / "c" / "run", "running")   # four levels down: not looked for
    with pytest.raises(SSFInputError, match="holds no run folder"):
        folder_status(tmp_path / "empty")
    assert main(["status", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "holds no run folder" in err and "allowed:" in err and err.count("\n") == 1
    assert main(["status", str(tmp_path / "nowhere")]) == 2 and "does not exist" in capsys.readouterr().err
