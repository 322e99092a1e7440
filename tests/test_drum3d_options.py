"""drum3d study options (docs/model.md sections 2.1 and 2.4) and the packing read-out they are judged by.

- `analysis.packing_order`: a simple-cubic lattice has every bond along its axes (share 1,
  coordination 6 less the surface), the same lattice turned 45 degrees about x has a third of
  its bonds aligned with y and all with x, random points a fifth.
- `analysis.rate_profile`: a bed turning as a solid body reads q = 1 in every band, one at
  half the drum's rate 0.5, grains carried back count as flowing; the drum's sense is honoured.
- `end_plate_friction` reaches the two end plates (their own Coulomb coefficient) and nothing
  else; the default leaves them at the wall's mu_pw (mu None).
- `fill_pattern`: the default fill settles as the lattice it was dropped from (most bonds
  aligned with the axes), grains dropped from random places (no two closer than d, all in the
  drum) settle as a random packing (about a fifth aligned, hardly a grain in a lattice).
- `colouring=both`: the tags carry the axial half in bit 0 and the horizontal layer in bit 1;
  a run reads the same radial entropy as `layers` and the same axial profile as `halves` from
  the same bed, plus the measured axial slice entropy (0 for unmixed halves, ~1 for a bed whose
  halves are mixed) and when it reached 0.9.
- `baffle_twist`: every curved-baffle particle lies on one of four helices theta(y) =
  pi/2 + k pi/2 + 2 pi twist (y / L + 1/2), for the default quarter turn and for a half turn;
  a half turn packs up to 18 baffle particles into a grid cell (16 for the grains alone were
  the capacity before), and the bed settles among them without a grid-cell overflow.
"""
import math

import numpy as np
import pytest

from ssf_taichi.analysis import packing_order, rate_profile
from ssf_taichi.errors import SSFInputError

D_P = 4.9e-3


@pytest.fixture(autouse=True)
def _private_cache(ssf_cache, monkeypatch):
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))


def _lattice(k=10, spacing=1.0):
    g = np.arange(k) * spacing * D_P
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_packing_order_of_lattices_and_random_points():
    x = _lattice()
    o = packing_order(x, D_P)
    assert o["aligned_share"] == 1.0 and o["lattice_grains"] == 1.0
    assert o["coordination"] == pytest.approx(3 * 2 * 9 / 10)     # 3 axes x 2 x (k - 1) / k
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    turned = x @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T    # 45 degrees about x
    assert packing_order(turned, D_P, axis=1)["aligned_share"] == pytest.approx(1 / 3)
    assert packing_order(turned, D_P, axis=0)["aligned_share"] == 1.0
    rng = np.random.default_rng(0)
    r = packing_order(rng.uniform(0, 20 * D_P, (4000, 3)), D_P, reach=3.0)
    assert r["aligned_share"] == pytest.approx(0.2, abs=0.02)


@pytest.mark.parametrize("omega", [0.21, -0.5])
def test_rate_profile_reads_solid_body_lag_and_backflow(omega):
    rng = np.random.default_rng(2)
    R = 0.15
    rho = R * np.sqrt(rng.uniform(0.01, 1.0, 5000))
    th = rng.uniform(0, 2 * np.pi, 5000)
    x = np.stack([rho * np.cos(th), rng.uniform(-0.1, 0.1, 5000), rho * np.sin(th)], 1)
    solid = omega * np.stack([x[:, 2], np.zeros(5000), -x[:, 0]], 1)      # omega e_y x r
    deep = (R - rho) / D_P >= 10
    v = np.where(deep[:, None], -solid, 0.5 * solid)      # the outer 10 d lag, the rest flows back
    full = rate_profile(x, solid, omega, R, D_P)
    assert all(b["median_q"] == pytest.approx(1.0) and b["solid"] == 1.0 for b in full)
    bands = rate_profile(x, v, omega, R, D_P, bands_d=(0, 5, 10, 40))
    assert [b["median_q"] for b in bands] == pytest.approx([0.5, 0.5, -1.0])
    assert [b["flowing"] for b in bands] == [0.0, 0.0, 1.0] and bands[0]["solid"] == 0.0
    half = rate_profile(x, v, omega, R, D_P, bands_d=(0, 5), select=x[:, 1] > 0)[0]
    assert 0 < half["n"] < bands[0]["n"]


def _drum3d(**over):
    from ssf_taichi.scene import Context, load_scene, resolve_params
    scene = load_scene("drum3d")
    p = resolve_params(scene, {"n_particles": 700, "diameter": 0.1, "length": 0.05, "settle_time": 0.3,
                               **over})
    return scene.build(p, Context(log=lambda s: None)).model


def test_inclined_drum_tilts_gravity_along_the_axis(ti_cpu):
    """Axis (y) inclined by 20 degrees, +y end up: gravity has g sin 20 along -y and g cos 20
    along -z; a level drum has none along the axis."""
    from ssf_taichi.constants import GRAVITY
    a = math.radians(20.0)
    assert _drum3d(incline_deg=20.0, settle_time=0.0).gravity == pytest.approx(
        (0.0, -GRAVITY * math.sin(a), -GRAVITY * math.cos(a)), rel=1e-12)
    assert _drum3d(settle_time=0.0).gravity == pytest.approx((0.0, 0.0, -GRAVITY), rel=1e-12)


def test_end_plate_friction_reaches_the_plates(ti_cpu):
    plates = lambda m: {w.name: w.mu for w in m.walls if w.name.startswith("end_plate")}   # noqa: E731
    assert plates(_drum3d(end_plate_friction=0.25, settle_time=0.0)) == {"end_plate_front": 0.25,
                                                                         "end_plate_back": 0.25}
    default = _drum3d(settle_time=0.0)
    assert plates(default) == {"end_plate_front": None, "end_plate_back": None}
    assert all(getattr(w, "mu", None) is None for w in default.walls)


def test_random_fill_settles_a_random_bed(ti_cpu):
    lattice = packing_order(np.asarray(_drum3d().x), D_P)
    rand = packing_order(np.asarray(_drum3d(fill_pattern="random").x), D_P)
    assert lattice["aligned_share"] > 0.8 and lattice["lattice_grains"] > 0.8, lattice
    assert rand["aligned_share"] < 0.3 and rand["lattice_grains"] < 0.1, rand


def test_random_places_do_not_overlap_and_stay_inside():
    from scipy.spatial import cKDTree

    from ssf_taichi import fill
    R, L = 0.05, 0.05
    x = fill.random_in_cylinder(R, L, 1200, D_P, rng=np.random.default_rng(1))   # room for 1560
    assert len(x) == 1200
    assert cKDTree(x).query(x, k=2)[0][:, 1].min() >= D_P
    assert np.hypot(x[:, 0], x[:, 2]).max() <= R - D_P / 2 and np.abs(x[:, 1]).max() <= L / 2 - D_P / 2
    lo, hi = np.quantile(x[:, 1], [0.02, 0.98])     # spread along the whole drum
    assert lo < -0.4 * L and hi > 0.4 * L
    # in the lowest part whose volume holds them at 0.3 (a quarter of the drum for 400 grains)
    assert fill.random_in_cylinder(R, L, 400, D_P)[:, 2].max() < -0.25 * R
    with pytest.raises(SSFInputError, match="n_particles = 2000 does not fit .* n_particles <= 1560"):
        fill.random_in_cylinder(R, L, 2000, D_P)


def test_colouring_both_carries_layers_and_halves(ti_cpu, tmp_path):
    import csv
    import json

    from ssf_taichi.analysis import axial_entropy
    from ssf_taichi.analysis_run import colours
    from ssf_taichi.run import run_scene
    from ssf_taichi.settle import layer_tags
    m = _drum3d(colouring="both", incline_deg=20.0)    # inclined: the bed settles off the middle
    x, tag = np.asarray(m.x), np.asarray(m.tag)[: m.n_grains]
    assert np.array_equal(tag & 1, x[:, 1] > 0) and np.array_equal(tag >> 1, layer_tags(x))
    assert np.array_equal(colours(tag, {"tag_bit": 1}), layer_tags(x))
    assert np.array_equal(colours(tag, {}), tag)
    first = {}
    for col in ("both", "layers", "halves"):
        out = tmp_path / col
        run_scene("drum3d", {"n_particles": 700, "diameter": 0.1, "length": 0.05, "settle_time": 0.3,
                             "colouring": col, "rpm": 10.0, "incline_deg": 20.0}, duration_s=0.02, out_dir=out,
                         frames=0, movie="none", progress=False, log=lambda s: None)
        with open(out / "metrics.csv", newline="") as f:
            first[col] = next(csv.DictReader(f))
        first[col]["results"] = json.loads((out / "summary.json").read_text())["results"]
    both, layers, halves = first["both"], first["layers"], first["halves"]
    assert float(both["entropy"]) == pytest.approx(float(layers["entropy"]), abs=1e-12)
    assert float(layers["entropy"]) < 0.5       # layers unmixed at the start
    assert not halves["entropy"]                # halves: no radial entropy
    assert float(both["axial_mixed_fraction_left"]) == float(halves["axial_mixed_fraction_left"]) == 0.0
    assert float(both["axial_entropy"]) == float(halves["axial_entropy"]) == 0.0
    assert both["results"]["rotations_to_axial_mixed_measured"] is None     # far from mixed
    assert 0 <= both["results"]["final_axial_entropy"] < 0.2
    assert axial_entropy(np.full(10, 0.5)) == pytest.approx(1.0)
    # the bed's axial centre: the mean axial position of the grains (at rest, from the model),
    # below the middle of the inclined drum
    assert np.mean(x[:, 1]) < -1e-3
    assert float(both["axial_centre_m"]) == pytest.approx(float(np.mean(x[:, 1])), abs=2e-4)
    assert both["results"]["final_axial_centre_m"] == pytest.approx(float(np.mean(x[:, 1])), abs=2e-4)


def test_colouring_both_refuses_a_file_with_tags(ti_cpu, tmp_path):
    f = tmp_path / "bed.csv"
    f.write_text("x,y,z,radius,tag\n0.0,0.0,-0.03,0.00245,1\n0.01,0.01,-0.03,0.00245,0\n")
    with pytest.raises(SSFInputError, match="colouring = 'both' .* init_file without tags"):
        _drum3d(colouring="both", init_file=str(f), settle_time=0.0)
    g = tmp_path / "bed_untagged.csv"
    g.write_text("x,y,z,radius\n0.0,0.01,-0.03,0.00245\n0.01,-0.01,-0.03,0.00245\n")
    tag = np.asarray(_drum3d(colouring="both", init_file=str(g), settle_time=0.0).tag)[:2]
    assert sorted(tag.tolist()) == [0, 3] or sorted(tag.tolist()) == [1, 2]


@pytest.mark.parametrize("twist", [None, 0.5])
def test_baffle_twist_sets_the_helices(ti_cpu, twist):
    L = 0.05
    over = {} if twist is None else {"baffle_twist": twist}
    g = _drum3d(baffles="curved", settle_time=0.0, **over).geom_ref
    th = np.arctan2(g[:, 2], g[:, 0]) - 2 * np.pi * (twist or 0.25) * (g[:, 1] / L + 0.5) - np.pi / 2
    off = np.angle(np.exp(4j * th))        # 0 on one of the four helices
    assert len(g) > 100 and np.abs(off).max() < 1e-6


def test_half_turn_baffles_fit_the_grid(ti_cpu):
    from ssf_taichi.model import geometry_per_cell
    m = _drum3d(baffles="curved", baffle_twist=0.5, diameter=0.15, length=0.1, n_particles=3000,
                settle_time=0.01)     # 480 steps: the guards check the grid at step 200 and 400
    assert geometry_per_cell(m, m.cell_size) > 16      # more than the old capacity held
