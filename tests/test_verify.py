"""The work-precision report (`python -m ssf_taichi verify`; docs/model.md sections 1, 5 and 6) on
its cheapest sweep.

`run_verify(smoke=True, cases=[...])` runs the collision case with four dt values (t_n/25 ..
t_n/200, 32 contact phases each, default 'predicted' estimate) and writes the report. Stated
tolerances at the default dt (t_n_pair/100, thesis 2e-5 s) against the analytic e = 0.1014:
  mean over contact phases |rel. error| < 0.5 % (measured -0.24 %),
  worst single phase       |rel. error| < 6 %   (measured -4.4 %: the dashpot switches on and off
                                                 mid-step, a first-order term of about beta dt);
observed order of the phase-mean restitution 1.5 .. 2.6 (expected 2), of the contact time and
the peak overlap 1.8 .. 2.2 (expected 2).
"""
import json

import pytest

from ssf_taichi.verify import CASES, run_verify


@pytest.fixture(scope="module")
def smoke_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify")
    return out, run_verify(smoke=True, out_dir=out, cases=["guards", "collision"], log=lambda s: None)


def test_report_files_exist(smoke_report):
    out, rep = smoke_report
    assert (out / "report.md").is_file() and (out / "report.json").is_file()
    for name in rep["cases"]["collision"]["plots"]:
        assert (out / "plots" / name).is_file()
    data = json.loads((out / "report.json").read_text())
    assert data["cases"]["collision"]["status"] == "ok" and data["cases"]["guards"]["status"] == "ok"
    md = (out / "report.md").read_text()
    assert "JIT compilation is excluded" in md and "ti.sync()" in md
    assert "collision_restitution_vs_walltime.png" in md


def test_restitution_error_at_default_dt(smoke_report):
    _out, rep = smoke_report
    head = rep["cases"]["collision"]["headline"]
    assert abs(head["e_err_mean_default_dt_pair_unclamped_predicted"]) < 0.005
    assert abs(head["e_err_worst_default_dt_pair_unclamped_predicted"]) < 0.06
    assert abs(head["e_err_mean_default_dt_wall_unclamped_predicted"]) < 0.005


def test_observed_order_near_two(smoke_report):
    _out, rep = smoke_report
    orders = rep["cases"]["collision"]["data"]["orders"]["pair unclamped predicted"]
    assert 1.5 < orders["err_e_mean"] < 2.6
    assert 1.8 < orders["err_t_n_mean"] < 2.2
    assert 1.8 < orders["err_delta_mean"] < 2.2


def test_runs_record_steps_and_wall_time(smoke_report):
    """Each pair-collision run records its step count (one per dt of the sweep) and a finite,
    non-negative wall time; how long it takes is measured in benchmarks/, not asserted here."""
    _out, rep = smoke_report
    runs = [r for r in rep["cases"]["collision"]["data"]["runs"] if r["kind"] == "pair"]
    assert len({r["steps"] for r in runs}) >= 4
    for r in runs:
        assert r["steps"] > 0 and r["wall_s"] >= 0 and r["wall_s"] < float("inf")


def test_registry_and_unknown_case(tmp_path):
    from ssf_taichi.errors import SSFInputError
    assert {"guards", "collision", "integrator", "friction", "stiffness", "precision", "heat", "water"} <= set(CASES)
    with pytest.raises(SSFInputError, match="unknown verify case"):
        run_verify(smoke=True, out_dir=tmp_path, cases=["nope"], log=lambda s: None)
