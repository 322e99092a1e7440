"""The --live path of the CLI: a window under a virtual X display (Debian's xvfb), and a clear
headless fallback without one. Skipped with a reason where Xvfb cannot be started."""
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ARGS = ["scene", "drum2d", "--live", "--set", "n_particles=60", "--set", "diameter=0.12",
        "--set", "settle_time=0.05", "--duration", "0.01", "--frames", "2", "--movie", "none",
        "--no-progress"]


def _run(tmp_path, env):
    env = dict(env, PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]),
               SSF_CACHE=str(tmp_path / "cache"))
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "ssf_taichi", *ARGS, "--out", str(out)], env=env,
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    return res, out


def test_live_window_under_xvfb(xvfb_display, tmp_path):
    res, out = _run(tmp_path, dict(os.environ, DISPLAY=xvfb_display))
    assert res.returncode == 0, res.stdout + res.stderr
    summ = json.loads((out / "summary.json").read_text())
    assert summ["live_window"] == "opened"
    assert (out / "frames" / "frame_00001.png").is_file()


def test_live_without_display_runs_headless(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    res, out = _run(tmp_path, env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "no display found" in res.stdout + res.stderr
    summ = json.loads((out / "summary.json").read_text())
    assert summ["live_window"].startswith("unavailable")
    assert summ["status"] == "completed"
