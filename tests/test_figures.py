"""The figures' data outlive the run folders: benchmarks/validate_mixer.py --plot merges the
case folders it finds with the series kept beside the figure (a CSV), the longer series of a
case winning, and rewrites the CSV."""
import importlib.util
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _validate_mixer():
    spec = importlib.util.spec_from_file_location("validate_mixer", ROOT / "benchmarks" / "validate_mixer.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _case(out: Path, name: str, rotations, rpm=5.0):
    d = out / name
    d.mkdir(parents=True)
    ent = 0.1 + 0.05 * np.asarray(rotations)
    rows = "\n".join(f"{r},{e}" for r, e in zip(rotations, ent))
    (d / "metrics.csv").write_text("rotations,entropy\n" + rows + "\n")
    ps = dict(omega_rad_s=-rpm * 2 * np.pi / 60, substrate="wheat", blade_width_m=0.02)
    (d / "summary.json").write_text(json.dumps(dict(parameters_si=ps)))
    return ent


def test_entropy_figure_keeps_series_of_folders_gone(tmp_path):
    vm = _validate_mixer()
    out, png = tmp_path / "runs", tmp_path / "fig" / "entropy.png"
    _case(out, "case3", [0.0, 1.0, 2.0, 3.0])
    _case(out, "case4", [0.0, 0.5, 1.0], rpm=1.0)
    vm.plot_entropy(out, png)
    assert png.stat().st_size > 0
    kept = png.with_suffix(".csv")
    # a later machine: case 3's folder is gone, case 4's holds a longer run, case 1 is new
    other = tmp_path / "later"
    ent4 = _case(other, "case4", [0.0, 0.5, 1.0, 1.5, 2.0], rpm=1.0)
    _case(other, "case1", [0.0, 1.0])
    _case(other, "case3", [0.0, 1.0])        # a shorter case 3 than the one kept
    s = vm.entropy_series(other, kept)
    assert sorted(s) == ["case1", "case3", "case4"]
    np.testing.assert_allclose(s["case3"][2], [0, 1, 2, 3])        # the kept, longer series
    np.testing.assert_allclose(s["case4"][2], [0, 0.5, 1, 1.5, 2])  # the folder's, longer
    np.testing.assert_allclose(s["case4"][3], ent4)
    assert s["case4"][0] == "wheat; 1 rpm; 20 mm blade" and s["case4"][1] == "wheat"
    vm.plot_entropy(other, png)
    again = vm.entropy_series(tmp_path / "nothing", kept)           # the CSV alone
    assert sorted(again) == ["case1", "case3", "case4"]
    np.testing.assert_allclose(again["case4"][3], ent4, atol=1e-5)


def test_plateau_line_reads_the_fit_and_flags_an_extrapolation():
    vm = _validate_mixer()
    r = np.arange(0.0, 40.0 + 1e-9, 0.25)
    sat = vm.plateau_text(r, 0.87 - 0.8 * np.exp(-r / 8.0))
    assert "S_inf 0.870" in sat and "tau 8.0 rotations" in sat and "extrapolated" not in sat
    line = vm.plateau_text(r[r <= 12], 0.1 + 0.02 * r[r <= 12])
    assert "rises +0.0200 per rotation" in line and "extrapolated" in line
    assert vm.plateau_text([0.0, 1.0], [0.1, 0.2]).startswith("rises +0.1000 per rotation")
    # a curve that bends over and then climbs again: the fit is flagged by its own tail slope
    kink = np.where(r < 12, 0.5 - 0.4 * np.exp(-r / 3.0), 0.5 - 0.4 * np.exp(-4.0) + 0.02 * (r - 12))
    assert "not levelling off as fitted" in vm.plateau_text(r[r <= 17], kink[r <= 17])
    assert "not levelling off as fitted" not in sat


def _args(**kw):
    import argparse
    a = dict(jobs=1, threads=None, resume=False, extend=False, rotations=12.0, frames=30, set=[],
             deadline=None)
    a.update(kw)
    return argparse.Namespace(**a)


def test_side_by_side_cases_share_the_cores(tmp_path, monkeypatch):
    """--jobs J gives each case cores // J threads (a partitioned run beside another one spins),
    --threads overrides; a killed run resumes from its checkpoint with them; a finished run is
    reused and a passed --max-hours starts nothing."""
    vm = _validate_mixer()
    monkeypatch.setattr(vm.os, "cpu_count", lambda: 4)
    d = tmp_path / "case2"
    what, cmd = vm.case_command(2, _args(jobs=2), d)
    assert what == "run" and cmd[cmd.index("--threads") + 1] == "2" and "case=2" in cmd
    assert vm.case_command(2, _args(jobs=8), d)[1][-1] == "1"
    assert vm.case_command(2, _args(jobs=1), d)[1][-1] == "4"
    assert vm.case_command(2, _args(jobs=2, threads=3), d)[1][-1] == "3"
    d.mkdir()
    (d / "checkpoint.npz").write_bytes(b"")
    (d / "summary.json").write_text(json.dumps(dict(status="running", rotations=12.0)))
    what, cmd = vm.case_command(2, _args(jobs=2, resume=True), d)
    assert what == "run" and cmd[cmd.index("--resume") + 1] == str(d) and cmd[-2:] == ["--threads", "2"]
    (d / "summary.json").write_text(json.dumps(dict(status="completed", rotations=12.0)))
    assert vm.case_command(2, _args(resume=True), d)[0] == "reuse"
    what, cmd = vm.case_command(2, _args(resume=True, extend=True, rotations=60.0), d)
    assert what == "run" and cmd[cmd.index("--rotations") + 1] == "60.0"
    assert vm.case_command(2, _args(deadline=0.0), d)[0] == "skip"
