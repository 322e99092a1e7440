"""Parameter sweeps (ssf_taichi/sweep.py) on a local dask cluster: the grid is validated before
anything runs, every run gets its folder and a row in sweep.csv, plots per result and swept key,
one failing run does not stop the others, and a rerun skips finished runs and retries failed ones.

Runs use the tiny scene tests/data/sweep_probe_scene.py (6 grains, 96 steps) on two worker
processes; the parent (pytest) never initialises Taichi. The run on an external scheduler is in
tests/test_sweep_scheduler.py.
"""
from __future__ import annotations

import csv
import json
import shlex
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from ssf_taichi.cli import main  # noqa: E402
from ssf_taichi.errors import SSFInputError  # noqa: E402
from ssf_taichi.sweep import parse_grid, plan  # noqa: E402

SCENE = str(Path(__file__).resolve().parent / "data" / "sweep_probe_scene.py")


def test_parse_grid_and_plan():
    g = parse_grid(["k=0,1, 2", "n=4,6"])
    assert g == {"k": ["0", "1", "2"], "n": ["4", "6"]}
    for bad, needle in (["k"], "KEY=V1"), (["k="], "at least one value"), (["k=1", "k=2"], "twice"):
        with pytest.raises(SSFInputError, match=needle):
            parse_grid(bad)
    specs = plan(SCENE, g, {"fail_k": "5"}, seeds=2)
    assert len(specs) == 3 * 2 * 2
    assert specs[0].name == "k=0_n=4_seed0" and specs[1].name == "k=0_n=4_seed1"
    assert specs[2].name == "k=0_n=6_seed0" and specs[-1].name == "k=2_n=6_seed1"
    assert specs[0].params == {"fail_k": "5", "k": "0", "n": "4"} and specs[0].resolved["k"] == 0
    with pytest.raises(SSFInputError, match=r"k = 500 .* out of range"):
        plan(SCENE, {"k": ["1", "500"]})
    with pytest.raises(SSFInputError, match="unknown parameter"):
        plan(SCENE, {"nope": ["1"]})
    with pytest.raises(SSFInputError, match="both swept"):
        plan(SCENE, {"k": ["1"]}, {"k": "2"})


def test_bad_grid_value_exits_2_before_any_run(tmp_path, capsys):
    code = main(["sweep", SCENE, "--grid", "k=1,500", "--out", str(tmp_path / "sw")])
    assert code == 2 and "k = 500" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


def _rows(path):
    with open(path, newline="") as fh:
        return {r["run"]: r for r in csv.DictReader(fh)}


def test_local_sweep_failure_then_rerun(tmp_path, capsys):
    out = tmp_path / "sw"
    marker = tmp_path / "fail-now"
    marker.write_text("")
    argv = ["sweep", SCENE, "--grid", "k=0,1", "--set", "fail_k=1", "--set", f"marker={marker}",
            "--duration", "0.002", "--out", str(out), "--workers", "2", "--no-progress"]
    assert main(argv) == 3                         # one run failed, the other completed
    err = capsys.readouterr().err
    assert "failed: k=1_seed0" in err and "fails on purpose" in err
    rows = _rows(out / "sweep.csv")
    assert list(rows) == ["k=0_seed0", "k=1_seed0"]
    ok, bad = rows["k=0_seed0"], rows["k=1_seed0"]
    assert ok["status"] == "completed" and ok["k"] == "0" and ok["seed"] == "0"
    assert float(ok["k_squared"]) == 0.0 and float(ok["run_time_s"]) > 0 and int(ok["steps"]) == 96
    assert bad["status"] == "failed" and "fails on purpose" in bad["error"]
    assert (out / "runs" / "k=1_seed0" / "error.txt").exists()
    done = out / "runs" / "k=0_seed0" / "summary.json"
    s = json.loads(done.read_text())
    assert s["status"] == "completed" and s["seed"] == 0
    cmd = shlex.split(s["command"])                # re-runnable as written
    assert cmd[:5] == ["python", "-m", "ssf_taichi", "scene", SCENE]
    assert f"marker={marker}" in cmd and "--out" in cmd and cmd[cmd.index("--out") + 1] == str(done.parent)
    mtime = done.stat().st_mtime_ns

    marker.unlink()                                # the failure is fixed: rerun the same sweep
    assert main(argv) == 0
    rows = _rows(out / "sweep.csv")
    assert [r["status"] for r in rows.values()] == ["completed", "completed"]
    assert float(rows["k=1_seed0"]["k_squared"]) == 1.0
    assert done.stat().st_mtime_ns == mtime        # the finished run was not run again
    assert (out / "runs" / "k=1_seed0.previous" / "error.txt").exists()   # the failed one kept aside
    assert "2 of 2 runs completed (1 finished earlier)" in capsys.readouterr().out
    plots = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert plots == ["drop_m_vs_k.png", "k_squared_vs_k.png"]
    js = json.loads((out / "sweep.json").read_text())
    assert js["grid"] == {"k": ["0", "1"]} and len(js["runs"]) == 2


def test_held_above_stop_rule():
    from ssf_taichi.sweep import HeldAbove
    import pickle
    stop = pickle.loads(pickle.dumps(HeldAbove("entropy", 0.9, rotations=0.25)))   # runs on a worker
    S = [0.5] * 10 + [0.91] * 10 + [0.8] + [0.95] * 40
    fired = [k for k, s in enumerate(S) if stop(dict(rotations=0.01 * k, entropy=s, time_s=k))]
    assert fired[0] == 21 + 25          # held from sample 21 (after the dip) for 0.25 rotation
    assert not HeldAbove()(dict(rotations=0.0, entropy=""))   # a row without the metric


def test_a_parameter_added_since_a_run_counts_at_its_default():
    """A finished run's summary written before the scene gained parameter `n` still matches a
    spec that leaves `n` at its default (6), not one that sets it."""
    spec, = plan(SCENE, {"k": ["1"]})
    old = {k: v for k, v in spec.resolved.items() if k != "n"}
    assert spec.same_parameters(old) and spec.same_parameters(spec.resolved)
    assert not spec.same_parameters({**old, "k": 2})
    other, = plan(SCENE, {"k": ["1"]}, fixed={"n": "7"})
    assert not other.same_parameters(old)


def test_runs_go_in_priority_order(tmp_path):
    """One worker, four runs whose priority rises with k: they run k = 3, 2, 1, 0 (plan order
    is 0..3), whatever dask hands out before it starts queueing."""
    from ssf_taichi.sweep import run_sweep
    out = tmp_path / "p"
    run_sweep(SCENE, {"k": ["0", "1", "2", "3"]}, duration_s=0.002, out_dir=out, workers=1,
              progress=False, log=lambda s: None, priority=lambda p, seed: p["k"])
    done = {k: (out / "runs" / f"k={k}_seed0" / "summary.json").stat().st_mtime_ns for k in range(4)}
    assert sorted(done, key=done.get) == [3, 2, 1, 0]


def test_one_thread_workers_get_the_serial_kernel():
    """Sweep workers run Taichi with one thread (TI_CPU_MAX_NUM_THREADS=1): the engine must see
    that thread count, not the machine's cores, or it picks a multi-threaded kernel for large beds
    and runs it on one thread (slower than the serial kernel)."""
    import os
    import subprocess
    import sys
    code = ("import numpy as np\n"
            "from ssf_taichi import runtime\n"
            "from ssf_taichi.engine import PARALLEL_ABOVE, PARTITIONED_ABOVE, Simulation\n"
            "from ssf_taichi.material import WHEAT\n"
            "from ssf_taichi.model import ModelBuilder\n"
            "runtime.init('cpu', 'f64')\n"
            "n = max(PARALLEL_ABOVE, PARTITIONED_ABOVE) + 1\n"
            "d = 1.05 * WHEAT.d_p; k = int(np.ceil(n ** (1 / 3)))\n"
            "g = (np.arange(k) + 0.5) * d\n"
            "x = np.array(np.meshgrid(g, g, g, indexing='ij')).reshape(3, -1).T[:n]\n"
            "b = ModelBuilder(3, WHEAT); b.add_grains(x)\n"
            "m = b.finalize((0.0,) * 3, (k * d,) * 3)\n"
            "print(runtime.current()['threads'], Simulation(m).kernel)\n")
    out = {}
    for threads in ("1", "2"):
        env = dict(os.environ, TI_CPU_MAX_NUM_THREADS=threads, TI_SKIP_VERSION_CHECK="ON")
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        out[threads] = r.stdout.split()[-2:]
    assert out["1"] == ["1", "serial"]
    assert out["2"] == ["2", "partitioned"]
