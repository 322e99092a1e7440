"""Read-outs that turn a run's samples into the thesis' numbers, on synthetic data with known
answers: the axial dispersion results of a 3D run (docs/model.md section 4, Table 3.I), the
grain-weighted mean of the 3D slice entropy (section 3.1) and the free-surface origin of the
moisture depth profiles (section 6.4, Fig. 5.2)."""
import numpy as np
import pytest

from ssf_taichi.analysis import axial_entropy, entropy_3d_slices, hogg_profile, rotations_to_mixed
from ssf_taichi.analysis_run import axial_results
from ssf_taichi.modules.sampling import depth_profile

L = 0.2          # m, the thesis' drum length
N_SLICES = 10


def _slice_means(N, D, sub=200):
    """Fraction of colour 1 averaged over each of the N_SLICES slices (what particle counts
    measure), from Eq. 3.10 at N rotations; slice centres in drum-centred coordinates (m)."""
    w = L / N_SLICES
    centres = -L / 2 + (np.arange(N_SLICES) + 0.5) * w
    u = (np.arange(sub) + 0.5) / sub - 0.5
    pts = (centres[:, None] + L / 2) + u[None, :] * w          # from the end plate
    return centres, hogg_profile(pts, N, D, L).mean(axis=1)


def test_axial_results_recover_the_dispersion_of_synthetic_profiles():
    D = 1.2e-4      # m^2/rev (straight baffles, thesis 1.6e-4)
    profiles = [(0.0, *_slice_means(0.0, D))] + [(float(k), *_slice_means(float(k), D)) for k in (1, 2, 3)]
    res = axial_results(profiles, L, N_SLICES, rotating=True)
    assert res["dispersion_m2_per_rev"] == pytest.approx(D, rel=1e-4)
    by = res["dispersion_by_rotation_m2_per_rev"]
    assert sorted(by) == ["1", "2", "3"]
    for v in by.values():
        assert v == pytest.approx(D, rel=1e-4)
    assert res["rotations_to_axial_mixed"] == pytest.approx(rotations_to_mixed(D, L, 0.9, N_SLICES), rel=1e-3)
    assert res["final_axial_entropy"] == pytest.approx(axial_entropy(profiles[-1][2]), rel=1e-12)
    assert res["rotations_to_axial_mixed_measured"] is None      # S < 0.9 after 3 rotations at this D
    # profiles before 0.05 rotation only: no fit; a drum at rest: no measured read-out
    early = axial_results(profiles[:1], L, N_SLICES, rotating=False)
    assert early["dispersion_m2_per_rev"] is None and "final_axial_entropy" not in early


def test_axial_results_read_colour_one_at_the_far_end():
    """The start is colour 1 in the half towards +y (the fit's 'second' half): the profile the
    other way round is no diffusion from that start and must not fit the same D."""
    D = 1.2e-4
    profiles = [(float(k), c, C[::-1]) for k in (1, 2, 3) for c, C in [_slice_means(float(k), D)]]
    res = axial_results(profiles, L, N_SLICES, rotating=True)
    assert not res["dispersion_m2_per_rev"] == pytest.approx(D, rel=0.1)


def test_slice_entropy_mean_is_weighted_by_grains():
    """Slices of unequal population: the mean is the grain-weighted one, not the mean of the
    slices (a thin end slice must not count as much as a full one)."""
    rng = np.random.default_rng(3)
    full = rng.uniform([-0.1, -0.1, -0.1], [0.1, -0.05, 0.1], size=(30_000, 3))      # slice 0: layered
    thin = rng.uniform([-0.1, 0.05, -0.1], [0.1, 0.1, 0.1], size=(3_000, 3))         # slice 3: mixed
    pos = np.vstack([full, thin])
    tag = np.r_[(full[:, 2] > 0).astype(int), rng.integers(0, 2, len(thin))]
    per, mean = entropy_3d_slices(pos, tag, 0.05, 4, axis=1, axis_range=(-0.1, 0.1), origin=(-0.1, -0.1))
    assert per[0] == pytest.approx(0.0, abs=1e-12) and per[3] > 0.95
    assert np.isnan(per[1]) and np.isnan(per[2])                    # empty slices
    assert mean == pytest.approx((30_000 * per[0] + 3_000 * per[3]) / 33_000, rel=1e-12)
    assert mean < 0.1 < 0.5 * (per[0] + per[3])


def test_depth_profile_starts_one_grain_radius_above_the_top_centre():
    """Depths are measured from the free surface, which lies a grain radius above the highest
    grain centre on the axis line."""
    z = -np.linspace(0.05, 0.14, 10)
    x = np.column_stack([np.zeros(10), z])
    r = 0.0025
    out = depth_profile(x, np.arange(10.0), 0.15, 2, 0.01, grain_radius=r)
    s0 = 0.05 - r                                   # the surface, m from the centre along the axis
    half = (0.15 - s0) / 2
    assert out["depth_m"] == pytest.approx([half / 2, 1.5 * half], rel=1e-12)
    assert out["count"].tolist() == [int(((-z - s0) < half).sum()), int(((-z - s0) >= half).sum())]
