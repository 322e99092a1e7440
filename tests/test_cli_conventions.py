"""CLI conventions: --version; Taichi's start-up banner only with --verbose; every subcommand's
--help has an example and the exit statuses; `list` gives each scene's default run length and an
estimated run time; summary.json's `command` is re-runnable as written (quoted arguments).

Runs that initialise Taichi go through `python -m ssf_taichi` in subprocesses (tiny 2D box).
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ssf_taichi.cli import main

REPO = Path(__file__).resolve().parents[1]
TINY = ["scene", "box", "--set", "n_particles=20", "--set", "dim=2", "--set", "settle_time=0.01",
        "--duration", "0.001", "--frames", "0", "--no-progress"]


def _env(ssf_cache):
    env = dict(os.environ, SSF_CACHE=str(ssf_cache))
    env.pop("ENABLE_TAICHI_HEADER_PRINT", None)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])  # `python`
    return env


def test_version(capsys):
    from ssf_taichi import __version__
    with pytest.raises(SystemExit) as ei:
        main(["--version"])
    assert ei.value.code == 0 and capsys.readouterr().out.strip() == f"ssf_taichi {__version__}"


@pytest.mark.parametrize("sub", [None, "scene", "list", "verify", "pept", "sweep"])
def test_every_help_has_an_example_and_exit_statuses(capsys, sub):
    with pytest.raises(SystemExit) as ei:
        main(([sub] if sub else []) + ["--help"])
    out = capsys.readouterr().out
    assert ei.value.code == 0
    assert "example" in out and "python -m ssf_taichi" in out.split("example", 1)[1]
    assert "exit status:" in out and "  0  " in out
    if sub in (None, "scene", "sweep", "verify", "pept"):
        assert "  2  " in out and "130" in out
    if sub == "scene":
        assert "--vtk-every" in out and "--verbose" in out


def test_list_shows_run_length_and_estimate(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                       # no outputs/ here: reference-based estimates
    assert main(["list"]) == 0
    blocks = {b.split(":", 1)[0]: b for b in capsys.readouterr().out.strip().split("\n\n")}
    for name, block in blocks.items():
        line = [ln for ln in block.splitlines() if "default run:" in ln]
        assert len(line) == 1, (name, block[-300:])
        assert "estimated run time here ~" in line[0], line[0]
    assert "3 rotations at 0.5 rpm (6 min simulated)" in blocks["drum2d"]
    assert "12 rotations at 5 rpm" in blocks["helix_mixer"]
    # a completed run here with the default parameters is used instead of the reference
    from ssf_taichi.estimate import describe_run
    from ssf_taichi.scene import load_scene, resolve_params
    defaults = resolve_params(load_scene("probe"), {})
    run = tmp_path / "outputs" / "probe-x"
    run.mkdir(parents=True)
    run.joinpath("summary.json").write_text(json.dumps(dict(
        scene="probe", status="completed", simulated_time_s=10.0, wall_time_s=5.0, total_time_s=7.0,
        parameters={k: {"value": v, "unit": "-"} for k, v in defaults.items()})))
    from ssf_taichi.estimate import estimate_s
    est, basis = estimate_s(load_scene("probe"))
    assert est == pytest.approx(2.0 + 0.5 * 200.0) and basis == "from 1 earlier run in outputs/"
    assert "~2 min (from 1 earlier run in outputs/)" in describe_run("probe")


def test_banner_hidden_command_rerunnable_and_verbose(tmp_path, ssf_cache):
    env = _env(ssf_cache)
    out = tmp_path / "run one's"                      # a space and a quote: must be quoted
    res = subprocess.run([sys.executable, "-m", "ssf_taichi", *TINY, "--out", str(out)], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "[Taichi]" not in res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert shlex.split(s["command"]) == ["python", "-m", "ssf_taichi", *TINY, "--out", str(out)]
    first = s["results"]
    shutil.rmtree(out)
    res = subprocess.run(["bash", "-c", s["command"]], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    again = json.loads((out / "summary.json").read_text())
    assert again["status"] == "completed" and again["command"] == s["command"] and again["results"] == first
    res = subprocess.run([sys.executable, "-m", "ssf_taichi", *TINY, "--out", str(tmp_path / "v"), "--verbose"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "[Taichi] version" in res.stdout and "[Taichi] Starting on arch" in res.stdout
