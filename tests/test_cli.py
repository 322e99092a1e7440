"""Command line: input errors exit 2 with a message naming what is allowed; `list` and `--help`;
a headless drum2d smoke run writing the whole output contract.

Input-error cases call `ssf_taichi.cli.main([...])` in-process (fast; none of them gets as far
as initialising Taichi). The --dt case (which initialises Taichi before refusing), the smoke
run and one `--help` go through `python -m ssf_taichi` in a subprocess. The settled-bed cache is a private session folder (env SSF_CACHE, fixture
`ssf_cache`), so the smoke run neither reads nor writes the user's ~/.cache/ssf_taichi.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ssf_taichi.cli import main

REPO = Path(__file__).resolve().parents[1]


def run_main(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def isolated(ssf_cache, tmp_path, monkeypatch):
    """Run in tmp_path (so a default outputs/ folder could not land in the repo) with the
    private bed cache."""
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_unknown_scene_lists_available(capsys, isolated):
    code, _, err = run_main(capsys, "scene", "no_such_scene", "--out", str(isolated / "o"))
    assert code == 2
    assert "unknown scene 'no_such_scene'" in err
    assert "available:" in err and "drum2d" in err
    assert not (isolated / "o").exists()


def test_unknown_set_key_names_allowed_keys(capsys, isolated):
    code, _, err = run_main(capsys, "scene", "drum2d", "--set", "diametre=0.3",
                            "--out", str(isolated / "o"))
    assert code == 2
    assert "diametre" in err and "allowed:" in err
    for key in ("diameter", "fill", "rpm", "n_particles"):
        assert key in err
    assert not (isolated / "o").exists()


@pytest.mark.parametrize("setting, needle", [
    ("diameter=9", "[0.03, 3] m"),
    ("fill=0", "[0.01, 1]"),
    ("baffles=huge", "one of none, small, large"),
    ("n_particles=many", "not valid"),
])
def test_bad_value_names_the_range(capsys, isolated, setting, needle):
    code, _, err = run_main(capsys, "scene", "drum2d", "--set", setting, "--out", str(isolated / "o"))
    assert code == 2
    assert setting.split("=")[0] in err and needle in err, err
    assert not (isolated / "o").exists()


def test_zero_threads_is_refused(capsys, isolated):
    code, _, err = run_main(capsys, "scene", "drum2d", "--threads", "0", "--out", str(isolated / "o"))
    assert code == 2
    assert "threads" in err and "[1, 4096]" in err
    assert not (isolated / "o").exists()


def test_set_without_equals_is_refused(capsys, isolated):
    code, _, err = run_main(capsys, "scene", "drum2d", "--set", "diameter")
    assert code == 2 and "KEY=VALUE" in err


def test_dt_too_large_exits_2_with_range(tmp_path, ssf_cache):
    """In a subprocess: this path calls runtime.init, which must not reset the test process."""
    res = _python_m(["scene", "drum2d", "--set", "n_particles=50", "--dt", "1e-3", "--frames", "0",
                     "--out", str(tmp_path / "o"), "--no-progress"],
                    {"SSF_CACHE": str(ssf_cache)}, tmp_path, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "dt = 0.001 s is above the stability limit" in res.stderr
    assert "Allowed range: 0 < dt <=" in res.stderr and "--unsafe" in res.stderr
    assert not (tmp_path / "o" / "summary.json").exists()


def test_list_prints_parameters_with_units(capsys):
    code, out, _ = run_main(capsys, "list")
    assert code == 0
    blocks = {b.split(":", 1)[0]: b for b in out.strip().split("\n\n")}
    assert "drum2d" in blocks, out[:500]
    lines = {ln.split()[0]: ln for ln in blocks["drum2d"].splitlines()[1:]}
    assert set(lines) >= {"diameter", "fill", "rpm", "baffles", "n_particles", "settle_time"}
    assert "[m]" in lines["diameter"] and "default 0.3" in lines["diameter"]
    assert "[rpm]" in lines["rpm"]
    assert "[s]" in lines["settle_time"]
    assert "one of none, small, large" in lines["baffles"]


@pytest.mark.parametrize("argv", [["--help"], ["scene", "--help"], ["list", "--help"],
                                  ["verify", "--help"]])
def test_help_for_each_subcommand(capsys, argv):
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 0
    out = capsys.readouterr().out
    assert "usage:" in out
    if argv[0] == "scene":
        for opt in ("--set", "--rotations", "--duration", "--out", "--frames", "--movie", "--dt",
                    "--unsafe", "--no-progress", "--arch", "--precision", "--seed"):
            assert opt in out, opt
    if argv == ["--help"]:
        assert "scene" in out and "list" in out and "verify" in out


def test_bad_option_value_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as ei:
        main(["scene", "drum2d", "--frames", "-3"])
    assert ei.value.code == 2
    assert "--frames" in capsys.readouterr().err


def _python_m(args, env_extra, cwd, timeout=240):
    env = dict(os.environ, **env_extra)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    return subprocess.run([sys.executable, "-m", "ssf_taichi", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=timeout)


def test_python_m_help_entry_point(tmp_path):
    res = _python_m(["scene", "--help"], {}, tmp_path, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "--set" in res.stdout


def test_drum2d_smoke_run_writes_output_contract(tmp_path, ssf_cache):
    out = tmp_path / "run"
    res = _python_m(["scene", "drum2d", "--set", "n_particles=150", "--set", "diameter=0.15",
                     "--duration", "0.05", "--frames", "3", "--movie", "gif", "--out", str(out),
                     "--no-progress", "--threads", "1"], {"SSF_CACHE": str(ssf_cache)}, tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert (out / "frames" / "frame_00000.png").stat().st_size > 0
    assert len(list((out / "frames").glob("frame_*.png"))) == 3
    assert (out / "movie.gif").stat().st_size > 0
    assert (out / "plots" / "entropy.png").stat().st_size > 0
    assert list(ssf_cache.glob("bed_*.npz")), "settled bed not cached in SSF_CACHE"

    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for col in ("time_s", "rotations", "entropy", "kinetic_energy_J", "max_overlap_rel"):
        assert col in rows[0], col
    assert len(rows) >= 3
    times = [float(r["time_s"]) for r in rows]
    assert times[0] == 0.0 and times == sorted(times)
    assert times[-1] == pytest.approx(0.05, rel=0.02)
    for r in rows:
        assert 0.0 <= float(r["entropy"]) <= 1.0
        assert float(r["max_overlap_rel"]) < 0.25
        assert float(r["kinetic_energy_J"]) >= 0.0

    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    for key in ("scene", "parameters", "arch", "precision", "particles", "steps", "dt_s",
                "wall_time_s", "particle_steps_per_s", "seed", "versions", "results"):
        assert key in s, key
    assert s["scene"] == "drum2d" and s["arch"] == "cpu" and s["precision"] == "f64"
    assert s["particles"] == 150 and s["seed"] == 0
    assert s["threads"] == 1 and s["kernel"] == "serial"     # --threads reached Taichi's pool
    assert s["parameters"]["diameter"] == {"value": 0.15, "unit": "m"}
    assert s["parameters"]["n_particles"]["value"] == 150
    assert s["steps"] == round(0.05 / s["dt_s"])
    # default dt = t_n/100 of a wheat pair, t_n = pi / sqrt(k/m_eff - (eta/2 m_eff)^2), m_eff = m/2
    # (k_n 125 N/m, eta_n 0.079 kg/s, m 7.2e-5 kg; docs/model.md section 1.2), from the numbers
    m_eff = 7.2e-5 / 2
    t_n = 3.141592653589793 / (125.0 / m_eff - (0.079 / (2 * m_eff)) ** 2) ** 0.5
    assert s["dt_s"] == pytest.approx(t_n / 100, rel=1e-9)
    assert s["wall_time_s"] > 0 and s["particle_steps_per_s"] > 0
    ec = s["engine_counters"]
    assert ec["steps"] == s["steps"] and ec["reorders"] == 0   # 150 grains: no reordering
    # (a still bed needs no build after the first: the guards' checks no longer build)
    for k in ("neighbour_builds", "neighbour_repairs"):
        assert ec[f"{k}_per_1000_steps"] == pytest.approx(1000 * ec[k] / ec["steps"])
    assert "taichi" in s["versions"] and "ssf_taichi" in s["versions"]
    # Fr = omega^2 R / g at 0.5 rpm, R 0.075 m: (0.05236 1/s)^2 x 0.075 m / 9.81 = 2.096e-5 (hand value)
    assert s["results"]["froude"] == pytest.approx(2.096e-5, rel=1e-3)
    assert s["results"]["top_area_volume_ratio_per_m"] > 0
    # the unmixed bed lies below the level its grains reach with their colours shuffled
    r = s["results"]
    assert r["final_entropy"] + 0.2 < r["entropy_random_mixture"] <= 1.0 and r["entropy_random_mixture_sd"] >= 0


def test_verify_case_selection_and_exit_status(capsys, isolated, monkeypatch):
    """`verify --case` runs only the named cases; an unknown case exits 2 naming the allowed ones;
    a failed case makes verify exit 1 (not 0)."""
    code, out, err = run_main(capsys, "verify", "--case", "nosuch", "--out", str(isolated / "v0"))
    assert code == 2 and "unknown verify case(s) nosuch" in err and "darcy" in err and "twophase" in err
    from ssf_taichi.verify import common
    monkeypatch.setitem(common.CASES, "broken", common.Case("broken", "always fails",
                                                            lambda ctx: 1 / 0, order=0))
    code, out, err = run_main(capsys, "verify", "--case", "broken", "--out", str(isolated / "v1"))
    assert code == 1 and "FAILED cases: broken" in out
    rep = json.loads((isolated / "v1" / "report.json").read_text())
    assert list(rep["cases"]) == ["broken"] and rep["cases"]["broken"]["status"] == "failed"


def test_busy_cores_warning_only_for_a_partitioned_run_on_shared_cores():
    """A 2-thread partitioned run on an idle 2-core machine stays quiet; with two other threads
    running it is warned about, with the remedy; one-thread and serial runs never are. The
    count of threads running elsewhere leaves the caller out."""
    from ssf_taichi.run import busy_cores_warning, running_elsewhere
    assert busy_cores_warning("partitioned", 2, 0, 2) is None
    w = busy_cores_warning("partitioned", 2, 2, 2)
    assert w and "2 other threads running on 2 cores" in w and "--threads 1" in w
    assert busy_cores_warning("partitioned", 1, 3, 2) is None
    assert busy_cores_warning("serial", 2, 9, 2) is None
    assert busy_cores_warning("partitioned", 2, None, 2) is None
    assert busy_cores_warning("partitioned", 4, 3, 8) is None
    n = running_elsewhere(samples=2, wait_s=0.0)
    assert n is None or n >= 0
