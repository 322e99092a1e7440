"""Fast unit tests of ssf_taichi.analysis (pure numpy; no taichi, no device)."""

import math

import numpy as np
import pytest

from ssf_taichi.analysis import (
    DEFAULT_N_SLICES,
    axial_entropy,
    axial_profile,
    bed_height,
    entropy_3d_slices,
    entropy_cell_size_2d,
    entropy_of_mixing,
    entropy_plateau,
    fill_angle,
    fit_dispersion,
    froude,
    hogg_profile,
    mixing_time,
    random_mixture_entropy,
    rotations_to_mixed,
    top_area_volume_ratio,
)


def test_analysis_does_not_import_taichi():
    # Source check, robust to other tests having imported taichi in this process.
    import ast
    import pathlib

    import ssf_taichi.analysis as pkg

    for path in pathlib.Path(pkg.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            assert not any(n.split(".")[0] == "taichi" for n in names), path.name


# ---------------------------------------------------------------- entropy of mixing

def _lattice_2d(n=40, h=0.005):
    """Square lattice of n x n points at spacing h (m), shape (n*n, 2), cell-centred."""
    g = (np.arange(n) + 0.5) * h
    x, z = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([x.ravel(), z.ravel()])


def test_entropy_zero_for_separated_layers_on_cell_boundaries():
    pos = _lattice_2d(n=40, h=0.005)  # 0.2 m x 0.2 m
    tag = (pos[:, 1] > 0.1).astype(int)  # interface z = 0.1 m, a cell boundary below
    for cell in (0.01, 0.02, 0.05, 0.1):
        assert entropy_of_mixing(pos, tag, cell, origin=(0.0, 0.0)) == pytest.approx(0.0, abs=1e-15)


def test_entropy_3d_layers_and_unequal_fractions():
    rng = np.random.default_rng(1)
    pos = rng.uniform(0.0, 0.1, size=(5000, 3))
    tag = (pos[:, 2] >= 0.075).astype(int)  # quarter on top: X1 about 0.25
    assert entropy_of_mixing(pos, tag, 0.025, origin=(0, 0, 0)) == pytest.approx(0.0, abs=1e-15)


def test_entropy_near_one_for_random_mixture():
    rng = np.random.default_rng(42)
    n = 200_000
    pos = rng.uniform(0.0, 0.3, size=(n, 2))
    tag = rng.integers(0, 2, size=n)
    cell = entropy_cell_size_2d(n, 0.3 * 0.3, target_per_cell=400)
    s = entropy_of_mixing(pos, tag, cell)
    assert 0.95 < s <= 1.0 + 1e-12


def test_entropy_one_colour_is_nan():
    pos = _lattice_2d(10)
    assert math.isnan(entropy_of_mixing(pos, np.zeros(len(pos), int), 0.01))
    assert math.isnan(entropy_of_mixing(pos, np.ones(len(pos), int), 0.01))
    # mask that leaves one colour only
    tag = (pos[:, 0] > 0.025).astype(int)
    assert math.isnan(entropy_of_mixing(pos, tag, 0.01, mask=tag == 1))


def test_entropy_permutation_invariant():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-0.15, 0.15, size=(3000, 2))
    tag = ((pos[:, 1] + 0.02 * rng.standard_normal(3000)) > 0).astype(int)
    s = entropy_of_mixing(pos, tag, 0.03)
    perm = rng.permutation(3000)
    assert entropy_of_mixing(pos[perm], tag[perm], 0.03) == pytest.approx(s, rel=1e-12)
    assert 0.0 < s < 1.0


def test_entropy_hand_computed_two_cells():
    # cell A: 3 of colour 1, 1 of colour 0; cell B: 0 of colour 1, 4 of colour 0
    pos = np.array([[0.1, 0.1]] * 4 + [[1.1, 0.1]] * 4)
    tag = np.array([1, 1, 1, 0, 0, 0, 0, 0])
    h = lambda x: (x * np.log(x) if x > 0 else 0.0) + ((1 - x) * np.log(1 - x) if x < 1 else 0.0)
    expected = (h(0.75) * 4 / 8 + h(0.0) * 4 / 8) / h(3 / 8)
    assert entropy_of_mixing(pos, tag, 1.0, origin=(0, 0)) == pytest.approx(expected, rel=1e-12)


def test_entropy_weights_each_cell_by_its_grains():
    # Eq. 2.5: cell A holds 3 grains (2 of colour 1), cell B one grain of colour 0; the mixed
    # cell counts 3/4 of the bed, not 1/2, so an unweighted mean of the cells is wrong
    pos = np.array([[0.1, 0.1]] * 3 + [[1.1, 0.1]])
    tag = np.array([1, 1, 0, 0])
    h = lambda x: (x * np.log(x) if x > 0 else 0.0) + ((1 - x) * np.log(1 - x) if x < 1 else 0.0)
    expected = h(2 / 3) * 3 / 4 / h(0.5)
    got = entropy_of_mixing(pos, tag, 1.0, origin=(0, 0))
    assert got == pytest.approx(expected, rel=1e-12)
    assert abs(got - h(2 / 3) / 2 / h(0.5)) > 0.1


def test_entropy_bad_inputs():
    pos = _lattice_2d(4)
    with pytest.raises(ValueError, match="cell_size"):
        entropy_of_mixing(pos, np.zeros(16, int), 0.0)
    with pytest.raises(ValueError, match="colours 0 and 1"):
        entropy_of_mixing(pos, np.full(16, 2), 0.01)
    with pytest.raises(ValueError, match="tag must have shape"):
        entropy_of_mixing(pos, np.zeros(5, int), 0.01)


def test_cell_size_2d_thesis_example():
    # Thesis ch. 2: D = 0.3 m, eps = 0.33, N = 1137 with about 40 particles per cell, i.e. about
    # 10 x 10 cells over the drum: 0.3 m / 10 = 0.03 m. Hand value: bed area 0.33 pi 0.15^2 =
    # 0.023326 m^2, x 40 / 1137 = 8.2062e-4 m^2 per cell, edge sqrt(.) = 0.028647 m.
    edge = entropy_cell_size_2d(1137, 0.33 * math.pi * 0.15**2)
    assert edge == pytest.approx(0.028647, rel=1e-4)
    assert edge == pytest.approx(0.3 / 10, rel=0.05)
    e = entropy_cell_size_2d(4000, 0.5, target_per_cell=25)
    assert 4000 / (0.5 / e**2) == pytest.approx(25.0)
    with pytest.raises(ValueError):
        entropy_cell_size_2d(0, 1.0)


def test_entropy_3d_slices():
    rng = np.random.default_rng(7)
    n = 40_000
    pos = rng.uniform(-0.1, 0.1, size=(n, 3))
    # radially mixed for y > 0, radially layered (z) for y < 0
    tag = np.where(pos[:, 1] > 0, rng.integers(0, 2, n), (pos[:, 2] > 0).astype(int))
    per, mean = entropy_3d_slices(pos, tag, 0.05, 4, axis=1, axis_range=(-0.1, 0.1),
                                  origin=(-0.1, -0.1))
    assert per.shape == (4,)
    assert per[0] == pytest.approx(0.0, abs=1e-12) and per[1] == pytest.approx(0.0, abs=1e-12)
    assert per[2] > 0.95 and per[3] > 0.95
    assert mean == pytest.approx(np.mean(per), abs=0.01)
    # a slice of one colour is nan and excluded from the mean
    tag2 = tag.copy()
    tag2[pos[:, 1] < -0.05] = 1
    per2, mean2 = entropy_3d_slices(pos, tag2, 0.05, 4, axis_range=(-0.1, 0.1))
    assert math.isnan(per2[0]) and np.all(np.isfinite(per2[1:]))
    assert np.isfinite(mean2)


def test_mixing_time_interpolation_and_none():
    rot = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    s = np.array([0.1, 0.5, 0.8, 0.95, 0.97])
    assert mixing_time(rot, s) == pytest.approx(2.0 + 0.1 / 0.15)
    # synthetic exponential approach, sampled coarsely: linear interpolation of the samples
    r = np.linspace(0, 10, 21)
    curve = 1.0 - np.exp(-r / 2.0)
    i = np.flatnonzero(curve >= 0.9)[0]
    expect = r[i - 1] + (0.9 - curve[i - 1]) * (r[i] - r[i - 1]) / (curve[i] - curve[i - 1])
    assert mixing_time(r, curve) == pytest.approx(expect)
    assert abs(mixing_time(r, curve) - 2.0 * math.log(10.0)) < 0.05
    assert mixing_time(rot, s, threshold=0.99) is None
    assert mixing_time(rot, np.full(5, np.nan)) is None
    assert mixing_time(rot, np.full(5, 0.95)) == 0.0
    with pytest.raises(ValueError):
        mixing_time(rot[::-1], s)


def test_entropy_plateau_recovers_a_known_saturation_and_says_when_it_cannot():
    rng = np.random.default_rng(3)
    r = np.arange(0.0, 60.0 + 1e-9, 0.12)
    s = 0.87 - 0.8 * np.exp(-r / 9.0) + rng.normal(0.0, 0.005, r.size)
    p = entropy_plateau(r, s)
    assert p["s_inf"] == pytest.approx(0.87, abs=0.005)
    assert p["tau_rotations"] == pytest.approx(9.0, rel=0.05)
    assert p["constrained"] is True and p["rms"] == pytest.approx(0.005, rel=0.2)
    # the fit reaches 0.01 below the plateau where 0.8 exp(-n / 9) = 0.01
    assert p["rotations_to_within_0_01"] == pytest.approx(9.0 * math.log(80.0), rel=0.05)
    assert abs(p["tail_slope_per_rotation"]) < 0.003 and p["tail_span"] == pytest.approx([57.0, 60.0], abs=0.13)
    assert p["fit_tail_slope_per_rotation"] == pytest.approx(0.8 / 9.0 * math.exp(-58.5 / 9.0), rel=0.1)
    assert p["tail_outruns_fit"] is False
    # a straight line has not bent over: the best tau is longer than the span, flagged
    line = entropy_plateau(r[r <= 12], 0.1 + 0.02 * r[r <= 12])
    assert line["constrained"] is False
    assert line["tail_slope_per_rotation"] == pytest.approx(0.02, rel=1e-6)
    # a rising tail is a rising tail: the first 12 rotations of the curve still climb
    early = entropy_plateau(r[r <= 12], s[r <= 12])
    assert early["tail_slope_per_rotation"] == pytest.approx(0.8 / 9.0 * math.exp(-10.5 / 9.0), rel=0.3)
    # a run's repeated final row is taken once; too few samples: no fit, the slope only
    rr, ss = np.append(r[:30], r[29]), np.append(s[:30], s[29])
    assert entropy_plateau(rr, ss)["n_fitted"] == np.count_nonzero(r[:30] >= 1.0)
    few = entropy_plateau([0.0, 0.5, 1.0], [0.1, 0.2, 0.3])
    assert few["s_inf"] is None and few["tail_slope_per_rotation"] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="increasing"):
        entropy_plateau(r[::-1], s)
    with pytest.raises(ValueError, match="tail_rotations"):
        entropy_plateau(r, s, tail_rotations=0)


def test_random_mixture_entropy_is_the_level_of_the_cells_occupancy():
    # 2 grains per cell, half of each colour: a shuffled cell is mixed with probability
    # M / (2M - 1) ~ 1/2 (then S_cell = 1), else S_cell = 0, so S -> 0.5
    m = 4000
    x = np.stack([np.repeat(np.arange(m), 2) + 0.5, np.full(2 * m, 0.5)], axis=1)
    tag = np.repeat([0, 1], m)
    of = lambda t: entropy_of_mixing(x, t, 1.0)        # noqa: E731
    assert of(tag) == 0.0
    mean, sd = random_mixture_entropy(tag, of, n_draws=6, seed=1)
    assert mean == pytest.approx(m / (2 * m - 1), abs=0.015) and 0 < sd < 0.02
    assert random_mixture_entropy(tag, of, n_draws=6, seed=1) == (mean, sd)      # reproducible
    # 400 grains per cell: close to 1 (binomial spread of each cell's fraction: 1 - 1/(2 n ln 2) per cell)
    xb = np.stack([np.repeat(np.arange(10), 400) + 0.5, np.full(4000, 0.5)], axis=1)
    tb = np.repeat([0, 1], 2000)
    big, _ = random_mixture_entropy(tb, lambda t: entropy_of_mixing(xb, t, 1.0), n_draws=4)
    assert big == pytest.approx(1 - 1 / (2 * 400 * math.log(2)), abs=0.002)
    with pytest.raises(ValueError, match="n_draws"):
        random_mixture_entropy(tag, of, n_draws=0)


# ---------------------------------------------------------------- drum geometry (ch. 2 Appendix)

# Thesis Table 2.II: (D in m, eps, R_b in 1/m as printed)
TABLE_2_II = [(0.3, 0.2, 18.5), (0.3, 0.33, 12.3), (0.3, 0.4, 10.5), (0.15, 0.33, 24.8), (1.0, 0.33, 3.7)]


@pytest.mark.parametrize("diameter, eps, rb_thesis", TABLE_2_II)
def test_table_2_II_top_area_volume_ratio(diameter, eps, rb_thesis):
    assert top_area_volume_ratio(diameter / 2, eps) == pytest.approx(rb_thesis, abs=0.1)


def test_top_area_volume_ratio_scales_as_one_over_r():
    assert top_area_volume_ratio(0.075, 0.33) == pytest.approx(2 * top_area_volume_ratio(0.15, 0.33))


@pytest.mark.parametrize("eps", [1e-9, 1e-4, 0.05, 0.2, 0.33, 0.4, 0.5, 0.7, 0.99, 1 - 1e-9])
def test_fill_angle_round_trip(eps):
    theta = fill_angle(eps)
    assert 0.0 < theta < 2 * math.pi
    assert (theta - math.sin(theta)) / (2 * math.pi) == pytest.approx(eps, rel=1e-9, abs=1e-15)


def test_fill_angle_half_full_is_pi():
    assert fill_angle(0.5) == pytest.approx(math.pi, abs=1e-12)
    assert bed_height(0.15, 0.5) == pytest.approx(0.15, abs=1e-12)
    assert bed_height(0.15, 0.75) > 0.15


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5, float("nan"), "x"])
def test_bad_fill_level_messages(bad):
    with pytest.raises(ValueError, match=r"fill_level.*\(0, 1\)"):
        fill_angle(bad)
    with pytest.raises(ValueError, match="fill_level"):
        bed_height(0.15, bad)


@pytest.mark.parametrize("eps", [0.5, 0.6, 0.9])
def test_top_area_ratio_rejects_half_full(eps):
    with pytest.raises(ValueError, match="formula valid for fill_level < 0.5"):
        top_area_volume_ratio(0.15, eps)


def test_froude():
    # hand value at 0.5 rpm, R = 0.15 m: omega = 0.0523599 rad/s, omega^2 R / g = 4.19199e-5
    omega = 2 * math.pi * 0.5 / 60
    assert froude(omega, 0.15) == pytest.approx(4.19199e-5, rel=1e-5)
    # critical speed of a drum (centrifuging at the wall, Fr = 1): n_c = 42.3 / sqrt(D) rpm with
    # D in m (the textbook mill formula, 60 sqrt(2 g) / (2 pi) = 42.30 for g = 9.81)
    for D in (0.15, 0.3, 1.0):
        n_c = 42.3 / math.sqrt(D)
        assert froude(2 * math.pi * n_c / 60, D / 2) == pytest.approx(1.0, rel=2e-4)
    assert froude(-omega, 0.15, g=9.81) == froude(omega, 0.15)
    with pytest.raises(ValueError, match="radius_m"):
        froude(1.0, 0.0)


# ---------------------------------------------------------------- axial dispersion (ch. 3)

L = 0.2


def test_hogg_profile_initial_step_and_mass():
    s = np.linspace(0.0, L, 2001)[1:-1]
    c0 = hogg_profile(s, 0.0, 4e-5, L, n_terms=2000)
    away = np.abs(s - L / 2) > 0.01
    assert np.allclose(c0[away & (s > L / 2)], 1.0, atol=0.02)
    assert np.allclose(c0[away & (s < L / 2)], 0.0, atol=0.02)
    c0f = hogg_profile(s, 0.0, 4e-5, L, n_terms=2000, colour1_half="first")
    assert np.allclose(c0f, 1.0 - c0)
    # mass is conserved and the profile flattens to 1/2
    c = hogg_profile(s, 50.0, 4e-5, L)
    assert np.mean(c) == pytest.approx(0.5, abs=1e-3)
    assert np.allclose(hogg_profile(s, 1e5, 4e-5, L), 0.5, atol=1e-9)
    # zero flux at the end plates
    c_end = hogg_profile(np.array([0.0, 1e-6, L - 1e-6, L]), 20.0, 4e-5, L)
    assert abs(c_end[1] - c_end[0]) < 1e-6 and abs(c_end[3] - c_end[2]) < 1e-6


def test_axial_profile_counts():
    y = np.array([-0.099, -0.05, -0.01, 0.01, 0.02, 0.099, 0.1, 0.3])
    tag = np.array([0, 0, 1, 1, 0, 1, 1, 1])
    centres, C = axial_profile(y, tag, L, 4)
    assert np.allclose(centres, [-0.075, -0.025, 0.025, 0.075])
    assert np.allclose(C[:2], [0.0, 0.5]) and C[2] == pytest.approx(0.5) and C[3] == 1.0
    _, C2 = axial_profile(np.array([-0.09]), np.array([1]), L, 4)
    assert C2[0] == 1.0 and np.all(np.isnan(C2[1:]))


def _synthetic(D, N, n_slices, noise, seed):
    s = (np.arange(n_slices) + 0.5) * L / n_slices
    rng = np.random.default_rng(seed)
    return s, hogg_profile(s, N, D, L) + noise * rng.standard_normal(n_slices)


@pytest.mark.parametrize("D", [4e-5, 1e-4])
def test_fit_dispersion_recovers_D(D):
    s, c = _synthetic(D, 7.0, 20, 0.005, seed=11)
    assert fit_dispersion(s, c, 7.0, L) == pytest.approx(D, rel=0.05)
    s5, c5 = _synthetic(D, 5.0, 20, 0.005, seed=12)
    joint = fit_dispersion([s5, s], [c5, c], [5.0, 7.0], L)
    assert joint == pytest.approx(D, rel=0.05)


def test_dispersion_by_rotation_fits_each_whole_rotation_alone():
    """One D per whole rotation from that rotation's profile only (the thesis' read-out), with
    profiles that follow a different D at each rotation: a joint fit would give one value."""
    from ssf_taichi.analysis import dispersion_by_rotation
    n_sl = 10
    s = (np.arange(n_sl) + 0.5) * L / n_sl
    truth = {1: 2e-5, 2: 4e-5, 3: 6e-5}
    profiles = [(0.5, s - L / 2, hogg_profile(s, 0.5, 9e-5, L))]          # not a whole rotation
    for k, D in truth.items():
        profiles += [(k + 5e-6, s - L / 2, hogg_profile(s, k + 5e-6, D, L)),   # a sample a few steps off
                     (k + 0.05, s - L / 2, hogg_profile(s, k + 0.05, 9e-5, L))]
    got = dispersion_by_rotation(profiles, L)
    assert list(got) == [1, 2, 3]
    for k, D in truth.items():
        assert got[k] == pytest.approx(D, rel=1e-6), k
    # samples every 0.05 rotation that have drifted 0.003 off the whole rotations still count;
    # samples every 0.07 have none near 5 (the nearest, 4.97, is 0.03 off)
    drift = [(0.05 * q + 0.003, s - L / 2, hogg_profile(s, 0.05 * q + 0.003, 4e-5, L)) for q in range(1, 61)]
    assert list(dispersion_by_rotation(drift, L)) == [1, 2, 3]
    coarse = [(0.07 * q, s - L / 2, hogg_profile(s, 0.07 * q, 4e-5, L)) for q in range(1, 101)]
    assert 5 not in dispersion_by_rotation(coarse, L) and 7 in dispersion_by_rotation(coarse, L)


def test_fit_dispersion_exact_and_from_particles():
    s = (np.arange(10) + 0.5) * 0.02
    assert fit_dispersion(s, hogg_profile(s, 5.0, 4e-5, L), 5.0, L) == pytest.approx(4e-5, rel=1e-6)
    # drum-centred particle coordinates -> axial_profile -> fit (colour 1 on y > 0)
    rng = np.random.default_rng(5)
    y = rng.uniform(-L / 2, L / 2, 200_000)
    tag = (rng.uniform(size=y.size) < hogg_profile(y + L / 2, 6.0, 1e-4, L)).astype(int)
    centres, C = axial_profile(y, tag, L, 20)
    d = fit_dispersion(centres + L / 2, C, 6.0, L, slice_width_m=L / 20)
    assert d == pytest.approx(1e-4, rel=0.05)


def test_fit_dispersion_errors():
    s = np.linspace(0.01, 0.19, 10)
    with pytest.raises(ValueError, match="N_rot = 0"):
        fit_dispersion(s, hogg_profile(s, 0.0, 1e-4, L), 0.0, L)
    with pytest.raises(ValueError, match="no finite"):
        fit_dispersion(s, np.full(10, np.nan), 3.0, L)


def test_axial_entropy_limits():
    assert axial_entropy(np.array([0, 0, 1, 1.0])) == pytest.approx(0.0, abs=1e-15)
    assert axial_entropy(np.full(10, 0.5)) == pytest.approx(1.0)
    assert math.isnan(axial_entropy(np.zeros(4)))


def test_rotations_to_mixed_monotone_and_scaling():
    Ds = [1e-5, 4e-5, 7e-5, 1.6e-4, 5e-4]
    n = [rotations_to_mixed(D, L) for D in Ds]
    assert all(a > b for a, b in zip(n, n[1:]))
    # the model depends on D N / L^2 only
    assert n[1] * 4e-5 == pytest.approx(n[4] * 5e-4, rel=1e-8)
    assert rotations_to_mixed(4e-5, 2 * L) == pytest.approx(4 * n[1], rel=1e-8)
    # the threshold is met at the returned N
    w = L / DEFAULT_N_SLICES
    s = (np.arange(DEFAULT_N_SLICES) + 0.5) * w
    c = np.array([hogg_profile(np.linspace(a - w / 2, a + w / 2, 2001), n[1], 4e-5, L).mean() for a in s])
    assert axial_entropy(c) == pytest.approx(0.9, abs=1e-4)


def _images_slice_means(N_rot, D, length, n_slices):
    """Slice means of the axial profile by the method of images, independent of the Fourier
    series in axial.py: zero-flux end plates at +-L/2 and the step C = 1 for yc > 0 extend to a
    square wave of period 2L (C = 1 on [2mL, (2m+1)L)); free-space diffusion over N rotations
    (sigma^2 = 2 D N) turns each edge into a normal CDF, whose integral is sigma G(u),
    G(u) = u Phi(u) + phi(u)."""
    from scipy.stats import norm
    sigma = math.sqrt(2.0 * D * N_rot)
    G = lambda u: u * norm.cdf(u) + norm.pdf(u)  # noqa: E731
    edges = np.linspace(-length / 2, length / 2, n_slices + 1)
    a, b = edges[:-1], edges[1:]
    out = np.zeros(n_slices)
    for m in range(-6, 7):
        for c, sgn in ((2 * m * length, 1.0), ((2 * m + 1) * length, -1.0)):
            out += sgn * sigma * (G((b - c) / sigma) - G((a - c) / sigma))
    return out / (b - a)


def test_rotations_to_mixed_d4e5_value():
    """D = 4e-5 m^2/rev, L = 0.2 m, 10 slices, S = 0.9: the rotation count from an independent
    solution of the same diffusion problem (method of images, slice means in closed form, entropy
    by hand) agrees to 1e-6; it is about 91. Thesis Table 3.I prints 122 for D_sim = 4e-5: the
    thesis' slicing/threshold must differ from the 2 cm slices assumed here (open question,
    not a value pinned to the code)."""
    from scipy.optimize import brentq
    def h(x):   # x ln x + (1 - x) ln(1 - x), with 0 ln 0 = 0
        x = np.clip(np.asarray(x, float), 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.nan_to_num(x * np.log(x)) + np.nan_to_num((1 - x) * np.log(1 - x))

    def entropy_excess(N):
        c = _images_slice_means(N, 4e-5, L, 10)
        return np.mean(h(c)) / h(0.5) - 0.9

    n_ref = brentq(entropy_excess, 1.0, 1000.0, xtol=1e-10)
    c0 = _images_slice_means(1e-9, 4e-5, L, 10)
    assert np.allclose(c0, [0] * 5 + [1] * 5, atol=1e-5)    # the initial step is reproduced
    n = rotations_to_mixed(4e-5, L)
    assert n == pytest.approx(n_ref, rel=1e-6)
    assert 88.0 < n_ref < 94.0
    assert rotations_to_mixed(4e-5, L, n_slices=1) == 0.0
    with pytest.raises(ValueError, match="D must be > 0"):
        rotations_to_mixed(0.0, L)
    with pytest.raises(ValueError, match="threshold"):
        rotations_to_mixed(4e-5, L, threshold=1.0)
