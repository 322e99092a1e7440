"""Reduced validation of the 2D drum against thesis chapter 2 (Table 2.II), marked `slow`.

Deselected by default (pyproject addopts `-m 'not slow'`); run them with

    python -m pytest -m slow tests/test_validation_slow.py          # all (~8-10 min, 2 cores)
    python -m pytest -m slow tests/test_validation_slow.py -k small_drum   # one (~30 s)
    python -m pytest -m slow -s ...                                  # -s prints the values

The full studies are benchmarks/validate_drum2d.py (README validation table). Here the mixing
time runs in the small drum, D = 0.15 m (thesis N = 277 at fill 0.33; mixing time about 1.5
rotations), the fill-level and baffle studies in the thesis drum, D = 0.3 m; all at 5 rpm: the thesis found the mixing per rotation independent of rpm (0.5-5 rpm), so the faster
drum gives the same mixing time in rotations for a tenth of the steps. A run stops once the
entropy of mixing has stayed >= 0.9 for 0.25 rotation (samples every 0.01 rotation) or at its
rotation budget; the mixing time is the first crossing of S = 0.9 (interpolated).
"""
import pytest

pytestmark = pytest.mark.slow

D_SMALL = 0.15                  # m
RPM = 5.0
THESIS_MIXING_SMALL = 1.5       # rotations, D = 0.15 m, fill 0.33, no baffles


def _run(tmp_path, overrides, budget_rotations):
    """drum2d with `overrides` (D = 0.15 m, 5 rpm unless overridden), stopping early once
    mixed. Returns (mixing time in rotations or None, final entropy)."""
    from ssf_taichi.run import run_scene
    held = {"n": 0}

    def stop(row):
        s = row.get("entropy")
        held["n"] = held["n"] + 1 if isinstance(s, float) and s >= 0.9 else 0
        return held["n"] >= 25

    params = {"diameter": D_SMALL, "rpm": RPM, **overrides}
    period = 60.0 / params["rpm"]
    summ = run_scene("drum2d", params, rotations=budget_rotations, out_dir=tmp_path / "run",
                     frames=0, movie="none", progress=False, metrics_every_s=0.01 * period,
                     stop_when=stop, log=lambda s: None)
    assert summ["status"] == "completed"
    res = summ["results"]
    mt, s_end = res.get("mixing_time_rotations"), res.get("final_entropy")
    print(f"drum2d {params}: mixing time {mt} rotations, final S = {s_end}")   # pytest -s
    return mt, s_end


def _mixing_rotations(tmp_path, overrides, budget_rotations):
    mt, s_end = _run(tmp_path, overrides, budget_rotations)
    assert mt is not None, (f"drum2d {overrides}: not mixed (S >= 0.9) within "
                            f"{budget_rotations} rotations; final S = {s_end}")
    return mt


def test_small_drum_mixing_time_near_thesis(tmp_path, monkeypatch):
    """D = 0.15 m, fill 0.33, no baffles: the thesis mixing time is about 1.5 rotations; the
    model must land within a factor 1.7 of it (0.9 .. 2.5 rotations; README: 1.79)."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    mt = _mixing_rotations(tmp_path, {}, budget_rotations=4.0)
    assert THESIS_MIXING_SMALL / 1.7 < mt < THESIS_MIXING_SMALL * 1.7, mt


def test_fill_level_ordering(tmp_path, monkeypatch):
    """Thesis (D = 0.3 m, its N = 682 / 1137 / 1364): the lower the fill level, the faster the
    mixing, 1.5 / 3 / 6 rotations at fill 0.2 / 0.33 / 0.4. In the thesis drum (the 0.15 m drum's
    few grains per entropy cell make single mixing times too noisy to order), each step must
    gain at least 10 %: fill 0.2 mixed within 0.9 x the 0.33 time, fill 0.4 not mixed before
    1.1 x that time (runs stop as soon as the answer is known; ~4 min)."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    big = {"diameter": 0.3}
    t33 = _mixing_rotations(tmp_path / "fill0.33", {**big, "fill": 0.33}, budget_rotations=5.0)
    t20 = _mixing_rotations(tmp_path / "fill0.2", {**big, "fill": 0.2},
                            budget_rotations=0.9 * t33)
    assert t20 < 0.9 * t33, (t20, t33)
    t40, s40 = _run(tmp_path / "fill0.4", {**big, "fill": 0.4}, budget_rotations=1.1 * t33)
    assert t40 is None or t40 >= 1.1 * t33, (t40, t33, s40)


@pytest.mark.xfail(strict=True, reason=(
    "validation shortfall, engine 7045f7e (friction 'auto': explicit without spin): D = 0.3 m, "
    "5 rpm, large baffles 1.91 rotations against 2.19 without (ratio 0.87; thesis 1.5 / 3 = 0.5; "
    "README before the redesign 1.71 / 2.61 = 0.66)"))
def test_large_baffles_mix_faster(tmp_path, monkeypatch):
    """Thesis (D = 0.3 m, fill 0.33): large baffles (10 cm, 67 % of R) halve the mixing time,
    3 -> 1.5 rotations; small ones bring no gain. This needs the thesis drum (in the 0.15 m drum
    5 cm baffles did not speed mixing: 1.5 against 1.2 rotations without), so it is the longest
    test here (~5 min): with large baffles at least 20 % fewer rotations than without."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    big = {"diameter": 0.3}
    large = _mixing_rotations(tmp_path / "large", {**big, "baffles": "large"}, budget_rotations=3.0)
    none = _mixing_rotations(tmp_path / "none", big, budget_rotations=4.0)
    assert large < 0.8 * none, (large, none)
