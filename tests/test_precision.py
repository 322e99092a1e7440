"""The DEM state in float32 against float64 (verify case 'precision', ssf_taichi/verify/precision.py).

A grain in free flight at |x| = X moves by round(v dt / u) u per step in float32, u = ulp(X), and
by v dt to round-off in float64. Tolerances: float32 realised speeds equal that rounding to 1e-6
(relative: the spacing is constant over the flight); float64 to 1e-6 (measured <= 2.4e-8 at
0.1 mm/s and 0.5 m). The run's float32 warning states u / (2 dt) at the grid box's edge.
"""
import numpy as np
import pytest

from ssf_taichi import runtime
from ssf_taichi.verify.precision import flight_bound_holds, free_flight, v_frozen

DT = 2e-5
SPEEDS = (1e-4, 1e-3, 1e-2, 0.1)


@pytest.fixture(scope="module")
def flights():
    out = {}
    try:
        for p in ("f32", "f64"):
            runtime.init("cpu", p)
            out[p] = free_flight(SPEEDS, 100, DT)
    finally:
        runtime.init("cpu", "f64")
    return out


def _rounded_speed(X, v):
    u = float(np.spacing(np.float32(X)))
    return np.round(v * DT / u) * u / DT


def test_float64_flight_is_exact_to_round_off(flights):
    for r in flights["f64"]:
        assert abs(r["rel_err"]) < 1e-6, r


def test_float32_flight_rounds_each_step_to_the_position_spacing(flights):
    rows = flights["f32"]
    assert {r["distance_m"] for r in rows} == {0.075, 0.5}
    for r in rows:
        # the realised speed uses the float32 velocity: compare with its rounding
        v32 = float(np.float32(r["v_m_s"]))
        assert r["v_realised_m_s"] == pytest.approx(_rounded_speed(r["distance_m"], v32 * np.float32(DT) / DT),
                                                    rel=1e-6, abs=1e-9), r
    assert flight_bound_holds(rows, DT)     # |error| <= v_frozen / v for the grains that move
    by = {(r["distance_m"], r["v_m_s"]): r for r in rows}
    # below u / (2 dt) a grain stands still; at 0.5 m and this dt, 1 cm/s moves 3 ulp a step for 3.36: -10.6 %
    assert v_frozen(0.5, DT) == pytest.approx(np.spacing(np.float32(0.5)) / (2 * DT))
    assert 1e-3 < v_frozen(0.5, DT) < 1e-2 and 1e-4 < v_frozen(0.075, DT) < 1e-3
    assert by[(0.5, 1e-3)]["v_realised_m_s"] == 0.0 and by[(0.075, 1e-4)]["v_realised_m_s"] == 0.0
    assert by[(0.075, 1e-3)]["v_realised_m_s"] > 0
    assert abs(by[(0.5, 1e-2)]["rel_err"]) > 0.05 and abs(by[(0.075, 0.1)]["rel_err"]) < 3e-3


def test_float32_run_warning_names_the_frozen_speed():
    try:
        runtime.init("cpu", "f32")
        w = runtime.f32_motion_warning((-0.6, -0.6), (0.6, 0.5), DT)
        v0 = runtime.f32_frozen_speed(0.6, DT)
        assert v0 == np.spacing(np.float32(0.6)) / (2 * DT)
        assert w is not None and "precision f32" in w and f"{v0 * 1e3:.3g} mm/s" in w and "0.6 m" in w
        runtime.init("cpu", "f64")
        assert runtime.f32_motion_warning((-0.6, -0.6), (0.6, 0.5), DT) is None
    finally:
        runtime.init("cpu", "f64")


def test_float32_run_records_the_warning(tmp_path, ssf_cache, monkeypatch):
    """A scene run in float32 carries the warning into summary.json; a float64 run does not."""
    import json
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    try:
        for p in ("f32", "f64"):
            run_scene("drum2d", {"n_particles": 60}, duration_s=0.002, out_dir=tmp_path / p, frames=0,
                      movie="none", precision=p, log=lambda s: None)
            s = json.loads((tmp_path / p / "summary.json").read_text())
            assert s["precision"] == p and s["status"] == "completed"
            assert any("precision f32" in w for w in s["warnings"]) == (p == "f32")
    finally:
        runtime.init("cpu", "f64")


def test_verify_precision_case_smoke(tmp_path):
    """The report case on its smallest sweep: tables for free flight, collisions and one short
    drum turn in both precisions plus a second seed; the float32 error bound holds; float64 flies
    exactly; restitution in float32 within 2 % of float64's."""
    from ssf_taichi.verify import run_verify
    rep = run_verify(smoke=True, out_dir=tmp_path, cases=["precision"], log=lambda s: None)
    c = rep["cases"]["precision"]
    assert c["status"] == "ok", c.get("error")
    h = c["headline"]
    assert h["flight_bound_holds"] and h["flight_worst_rel_err"]["f64"] < 1e-6
    assert 0 < h["flight_worst_rel_err"]["f32"] < 0.5
    assert abs(h["restitution_rel_diff_f32_vs_f64"]["pair"]) < 0.02
    assert set(h["drums"]) == {"5rpm"} and h["drums"]["5rpm"]["f32_speedup"] > 0
    assert [t["title"].split(",")[0] for t in c["tables"]][:2] == ["Free flight", "Collisions at the default dt"]
    runs = {r["precision"] for r in c["data"]["drums"]}
    assert runs == {"f64", "f32", "f64 seed 1"}
    for name in c["plots"]:
        assert (tmp_path / "plots" / name).is_file()
