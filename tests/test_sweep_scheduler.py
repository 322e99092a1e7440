"""A sweep on a running dask scheduler (`sweep --scheduler ADDRESS`): a real `dask scheduler` and
`dask worker` started on localhost as subprocesses, two tiny runs (tests/data/sweep_probe_scene.py).
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from ssf_taichi.cli import main  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SCENE = str(REPO / "tests" / "data" / "sweep_probe_scene.py")


@pytest.fixture
def dask_cluster(tmp_path):
    dask = Path(sys.executable).parent / "dask"
    if not dask.exists():
        pytest.skip("the `dask` command is not installed next to this Python")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    sfile = tmp_path / "scheduler.json"
    procs = []
    try:
        procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--no-dashboard", "--scheduler-file", str(sfile)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp_path))
        for _ in range(300):
            if sfile.exists() and sfile.stat().st_size > 0:
                break
            time.sleep(0.05)
        else:
            pytest.fail("dask scheduler did not start")
        procs.append(subprocess.Popen([str(dask), "worker", "--scheduler-file", str(sfile), "--nthreads", "1",
                                       "--nworkers", "1", "--no-dashboard", "--no-nanny"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp_path))
        address = json.loads(sfile.read_text())["address"]
        from distributed import Client
        with Client(address, timeout="20s") as c:
            c.wait_for_workers(1, timeout=30)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_sweep_on_running_scheduler(dask_cluster, tmp_path):
    out = tmp_path / "sw"
    code = main(["sweep", SCENE, "--grid", "n=3,5", "--duration", "0.001", "--out", str(out),
                 "--scheduler", dask_cluster, "--no-progress"])
    assert code == 0
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["run"] for r in rows] == ["n=3_seed0", "n=5_seed0"]
    assert all(r["status"] == "completed" for r in rows)
    for r, n in zip(rows, (3, 5)):
        s = json.loads((out / r["folder"] / "summary.json").read_text())
        assert s["particles"] == n and s["status"] == "completed"


def test_several_sweeps_share_one_scheduler(dask_cluster, tmp_path):
    """run_sweeps: two sweeps run on one scheduler and both finish; a third with a bad key
    comes back as an error naming its folder, without stopping the others."""
    from ssf_taichi.sweep import run_sweeps
    jobs = [dict(scene=SCENE, grid={"n": [str(n)]}, duration_s=0.001, out_dir=tmp_path / f"s{n}",
                 progress=False, log=lambda s: None) for n in (3, 4)]
    jobs.append(dict(scene=SCENE, grid={"no_such_key": ["1"]}, duration_s=0.001, out_dir=tmp_path / "bad",
                     progress=False, log=lambda s: None))
    errors = run_sweeps(jobs, scheduler=dask_cluster)
    assert len(errors) == 1 and "bad" in errors[0] and "no_such_key" in errors[0]
    for n in (3, 4):
        s = json.loads((tmp_path / f"s{n}" / "runs" / f"n={n}_seed0" / "summary.json").read_text())
        assert s["status"] == "completed" and s["particles"] == n
