"""Hyphal bonds (ssf_taichi/modules/bonds.py, docs/model.md section 7): the force law, breaking,
no re-forming, equilibrium of a hanging chain, momentum of a bonded cluster, the strength
draws, pair finding, aggregates against hand-made graphs, the time step, bad input, and that a
model without bonds allocates no bond field."""
import math

import numpy as np
import pytest

from ssf_taichi.analysis.aggregates import aggregate_stats, classify, components
from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.modules import bonds as B
from ssf_taichi.modules.base import PhysicsModule

D = WHEAT.d_p
M = WHEAT.mass
G = 9.81


def _sim(x, params, gravity=0.0, v=None, extra=(), kernel="serial", dim=2, box=0.05, **kw):
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(dim, WHEAT, gravity=gravity)
    b.add_grains(np.asarray(x, float), v=None if v is None else np.asarray(v, float))
    mod = B.BondModule(params)
    b.add_module(mod)
    for e in extra:
        b.add_module(e)
    lo, hi = (-box,) * dim, (box,) * dim
    return Simulation(b.finalize(lo, hi), kernel=kernel, **kw), mod


class Hook(PhysicsModule):
    """A constant external force on chosen grains (N), settable between advances."""
    name = "hook"

    def __init__(self, n, dim=2):
        from ssf_taichi.forces import ExternalForce
        self.term = ExternalForce()
        self.f = np.zeros((n, dim))

    def force_terms(self, model):
        return [self.term]

    def build(self, sim):
        self.term.set(self.f)

    def set(self, f):
        self.f = np.asarray(f, float)
        self.term.set(self.f)


# ------------------------------------------------------------------ force law (static)

@pytest.mark.parametrize("dim", [2, 3])
def test_force_law_is_linear_in_the_gap_and_the_bond_breaks_for_good(ti_cpu, dim):
    Ft, gap_b = 0.02, 1e-3
    e = np.zeros(dim)
    e[0] = 1.0
    sim, mod = _sim([np.zeros(dim), e * (D + 0.3e-3)], B.BondParams(Ft, 0.0, gap_b), dim=dim)
    assert mod.bonds()["strength"].tolist() == [Ft]
    for g in (0.0, 1e-4, 3e-4, 6e-4, 9e-4, 0.999e-3):
        sim.set_positions(np.stack([np.zeros(dim), e * (D + g)]))
        f = sim.compute_forces()["f"]
        # attraction: grain 0 (left) pulled towards +x, grain 1 towards -x, magnitude Ft g / gap
        assert f[0] == pytest.approx(e * Ft * g / gap_b, rel=1e-12, abs=1e-15)
        assert f[1] == pytest.approx(-e * Ft * g / gap_b, rel=1e-12, abs=1e-15)
    assert mod.bonds()["alive"].all()
    sim.set_positions(np.stack([np.zeros(dim), e * (D + 1.001e-3)]))
    assert np.abs(sim.compute_forces()["f"]).max() == 0.0
    assert not mod.bonds()["alive"].any()
    for g in (5e-4, 1e-4, 0.0):  # back within the gap: no re-forming
        sim.set_positions(np.stack([np.zeros(dim), e * (D + g)]))
        assert np.abs(sim.compute_forces()["f"]).max() == 0.0
    assert not mod.bonds()["alive"].any()


def test_unequal_grains_measure_the_gap_between_surfaces(ti_cpu):
    from ssf_taichi.engine import Simulation
    r0, r1, g = 2.0e-3, 3.0e-3, 4e-4
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.0], [r0 + r1 + g, 0.0]], radius=[r0, r1])
    mod = B.BondModule(B.BondParams(0.02, 0.0))
    b.add_module(mod)
    sim = Simulation(b.finalize((-0.05, -0.05), (0.05, 0.05)))
    f = sim.compute_forces()["f"]
    assert f[0, 0] == pytest.approx(0.02 * g / 1e-3, rel=1e-12)
    assert f[1, 0] == pytest.approx(-0.02 * g / 1e-3, rel=1e-12)


def test_overlapping_bonded_pair_feels_only_the_contact_law(ti_cpu):
    sim, mod = _sim([[0.0, 0.0], [D - 1e-4, 0.0]], B.BondParams(0.05, 0.0))
    f = sim.compute_forces()["f"]
    assert mod.bonds()["alive"].all()
    assert f[0, 0] == pytest.approx(-WHEAT.k_n * 1e-4, rel=1e-12)      # at rest: the spring only


# ------------------------------------------------------------------ dynamics

def test_pair_pulled_apart_slowly_follows_the_law_and_breaks_at_the_gap(ti_cpu):
    """Opposite forces +-F(t) ramped slowly (F = Ft t / T): the gap follows F gap_b / Ft (the
    bond's period ~9 ms << T) and the bond breaks when F passes Ft, at t = T."""
    Ft, gap_b, T = 0.02, 1e-3, 0.4
    hook = Hook(2)
    sim, mod = _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(Ft, 0.0, gap_b), extra=(hook,))
    chunk = 40
    gaps, want = [], []
    while mod.bonds()["alive"].all() and sim.t < 1.5 * T:
        F = Ft * (sim.t + 0.5 * chunk * sim.dt) / T
        hook.set([[-F, 0.0], [F, 0.0]])
        sim.advance(chunk)
        x = sim.state()["x"]
        gaps.append(x[1, 0] - x[0, 0] - D)
        want.append(F * gap_b / Ft)
    t_break = mod.bonds()["t_break"][0]
    assert t_break == pytest.approx(T, rel=0.01)
    gaps, want = np.array(gaps[:-2]), np.array(want[:-2])
    assert len(gaps) > 100
    assert np.max(np.abs(gaps - want)) < 0.01 * gap_b
    assert gaps[-1] > 0.9 * gap_b


def test_pair_flying_apart_breaks_at_the_analytic_time(ti_cpu):
    """Pair at contact separating at speed u: the gap follows y = (u/w) sin(w t), w^2 =
    k_b / m_eff, k_b = Ft / gap_b, and the bond breaks when y passes gap_b."""
    Ft, gap_b, u = 0.0189, 1e-3, 1.0
    sim, mod = _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(Ft, 0.0, gap_b),
                    v=[[-u / 2, 0.0], [u / 2, 0.0]], dt=2e-6)
    sim.advance(1000)
    w = math.sqrt(Ft / gap_b / (M / 2))
    t_b = math.asin(w * gap_b / u) / w
    assert mod.bonds()["t_break"][0] == pytest.approx(t_b, abs=2 * sim.dt)
    v = sim.state()["v"]
    # after breaking the pair flies on at the speed the bond left: u cos(w t_b)
    assert v[1, 0] - v[0, 0] == pytest.approx(u * math.cos(w * t_b), rel=2e-3)


@pytest.mark.parametrize("perturb", [0.0, 0.25])
def test_hanging_chain_elongates_as_the_law_predicts(ti_cpu, perturb):
    """A vertical chain of K bonded grains hanging from a hook on the top grain (an upward force
    K m g): bond k from the bottom carries the weight of the k grains below, so its gap is
    gap_b k m g / Ft. Started there, the chain stays (to round-off); started with every
    elongation cut by a quarter, it oscillates about it (no damping in the bonds) with the predicted mean."""
    K, Ft, gap_b = 5, 0.0189, 1e-3
    eq = gap_b * np.arange(1, K) * M * G / Ft                 # gaps of bonds 1..K-1 from the bottom
    gaps = eq * (1 - perturb)
    z = np.concatenate([[0.0], np.cumsum(D + gaps)])
    hook = Hook(K)
    f = np.zeros((K, 2))
    f[-1, 1] = K * M * G
    hook.f = f
    sim, mod = _sim(np.stack([np.zeros(K), z], 1), B.BondParams(Ft, 0.0, gap_b), gravity=G, extra=(hook,),
                    box=0.06)
    assert len(mod.bonds()["i"]) == K - 1
    samples = []
    for _ in range(400):
        sim.advance(50)
        zz = sim.state()["x"][:, 1]
        samples.append(np.diff(zz) - D)
    samples = np.array(samples)
    assert mod.bonds()["alive"].all()
    if perturb == 0:
        assert np.max(np.abs(samples - eq)) < 1e-12
    else:
        assert np.abs(samples - eq).max() > 0.15 * eq.min()       # it does oscillate
        assert samples.mean(0) == pytest.approx(eq, rel=0.02)
        assert samples.min() > 0                                  # never touching: linear regime


@pytest.mark.parametrize("kernel", ["serial", "parallel"])
def test_bonded_cluster_conserves_momentum_and_a_resting_pair_stays(ti_cpu, kernel):
    rng = np.random.default_rng(3)
    x = np.array([[i * (D + 4e-4), j * (D + 4e-4)] for i in range(4) for j in range(4)])
    x += rng.uniform(-1e-4, 1e-4, x.shape)
    v = rng.normal(0.0, 0.02, x.shape)
    sim, mod = _sim(x, B.BondParams(0.02, 0.1), v=v, kernel=kernel)
    n_b = len(mod.bonds()["i"])
    assert n_b >= 20
    p0 = (v * M).sum(0)
    sim.advance(3000)
    st = sim.state()
    assert np.abs((st["v"] * M).sum(0) - p0).max() < 1e-15
    alive = mod.bonds()["alive"]
    assert alive.sum() >= 0.5 * n_b      # the cluster holds together
    # a touching bonded pair at rest stays exactly at rest
    sim2, _ = _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(0.02, 0.0), kernel=kernel)
    sim2.advance(5000)
    st2 = sim2.state()
    assert np.abs(st2["v"]).max() == 0.0
    assert np.abs(st2["x"] - np.array([[0.0, 0.0], [D, 0.0]])).max() == 0.0


def test_bonds_created_later_join_the_pairs_within_the_gap_then(ti_cpu):
    """create_at_s > 0: two grains approaching each other are bonded only once created."""
    u = 0.1
    sim, mod = _sim([[0.0, 0.0], [D + 5e-3, 0.0]], B.BondParams(0.02, 0.0, 1e-3, create_at_s=0.042),
                    v=[[u / 2, 0.0], [-u / 2, 0.0]])       # gap 0.8 mm at 0.042 s
    sim.advance(int(0.04 / sim.dt))
    assert len(mod.bonds()["i"]) == 0
    sim.advance(int(0.004 / sim.dt))
    b = mod.bonds()
    assert b["i"].tolist() == [0] and b["j"].tolist() == [1]


# ------------------------------------------------------------------ strengths, pairs, memory

def test_strength_draws_have_the_requested_mean_and_sd():
    n, mean = 200000, 0.0189
    s = B.draw_strengths(n, mean, 0.1, seed=1)
    assert abs(s.mean() - mean) < 4 * 0.1 * mean / math.sqrt(n)
    assert abs(s.std() - 0.1 * mean) < 4 * 0.1 * mean / math.sqrt(2 * n)
    wide = B.draw_strengths(n, mean, 1.0, seed=2)
    assert wide.min() > 0.0                       # draws <= 0 are drawn again
    assert np.array_equal(B.draw_strengths(10, mean, 0.1, 5), B.draw_strengths(10, mean, 0.1, 5))
    assert np.all(B.draw_strengths(7, mean, 0.0, 0) == mean)


def test_module_strengths_are_the_seeded_draws(ti_cpu):
    x = np.array([[i * (D + 5e-4), 0.0] for i in range(6)])
    _sim_, mod = _sim(x, B.BondParams(0.03, 0.2, seed=7))
    np.testing.assert_array_equal(mod.bonds()["strength"], B.draw_strengths(5, 0.03, 0.2, 7))


def test_find_pairs_against_brute_force():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 0.05, (300, 2))
    r = rng.uniform(0.002, 0.003, 300)
    i, j = B.find_pairs(x, r, 1e-3)
    gap = np.linalg.norm(x[:, None] - x[None], axis=2) - r[:, None] - r[None]
    want = {(a, b) for a in range(300) for b in range(a + 1, 300) if gap[a, b] <= 1e-3}
    assert set(zip(i.tolist(), j.tolist())) == want
    assert np.all(i < j) and list(zip(i, j)) == sorted(zip(i, j))
    assert any(gap[a, b] < 0 for a, b in want)     # overlapping pairs are bonded too


def test_packing_bound_covers_dense_packings():
    # hexagonal 2D packing at contact: 3 bonds per grain; the bound must not be below it
    assert B.packing_bound(1000, 2, D / 2, 1e-3) >= 3000
    assert B.packing_bound(1000, 3, D / 2, 1e-3) >= 6000


# ------------------------------------------------------------------ aggregates

def test_components_and_classes_of_a_hand_made_graph():
    # 0-1-2 chain, 3 alone, 4..28 a ring of 25, 29-30 a pair
    ring = list(range(4, 29))
    i = [0, 1] + ring + [29]
    j = [1, 2] + ring[1:] + [4] + [30]
    label, size = components(31, i, j)
    assert label[0] == label[1] == label[2] != label[3]
    assert size.tolist()[:4] == [3, 3, 3, 1]
    assert set(size[4:29]) == {25} and size[29] == size[30] == 2
    cls = classify(size)
    assert cls[3] == 0 and cls[0] == 1 and cls[29] == 1 and cls[10] == 2
    st = aggregate_stats(31, i, j)
    assert st["frac_single"] == pytest.approx(1 / 31)
    assert st["frac_small"] == pytest.approx(5 / 31)
    assert st["frac_large"] == pytest.approx(25 / 31)
    assert st["n_small"] == 2 and st["n_large"] == 1 and st["largest"] == 25
    # 20 grains are still small, 21 are large
    assert classify([20, 21]).tolist() == [1, 2]


# ------------------------------------------------------------------ time step and bad input

def test_time_step_accounts_for_the_bond_stiffness(ti_cpu):
    Ft = 2.0   # a very strong bond: k_b = 2000 N/m >> k_n
    sim, mod = _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(Ft, 0.1))
    k_b = Ft * (1 + 4 * 0.1) / 1e-3
    t_b = math.pi * math.sqrt(M / 2 / k_b)
    assert sim.dt == pytest.approx(t_b / 100, rel=1e-12)
    with pytest.raises(SSFInputError, match="dt"):
        _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(Ft, 0.1), dt=t_b / 20)
    weak, _ = _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(0.0189, 0.1))
    from ssf_taichi.material import choose_dt
    assert weak.dt == choose_dt(WHEAT, None, False)[0]    # thesis strengths leave t_n/100


@pytest.mark.parametrize("kw, match", [
    (dict(mean_strength_N=-0.01), "mean_strength"), (dict(mean_strength_N=float("nan")), "mean_strength"),
    (dict(gap_m=0.0), "gap"), (dict(gap_m=-1e-3), "gap"), (dict(sd_fraction=1.5), "sd_fraction"),
    (dict(sd_fraction=float("nan")), "sd_fraction")])
def test_bad_bond_parameters_are_refused(kw, match):
    with pytest.raises(SSFInputError, match=match):
        B.BondParams(**kw)


def test_gap_above_a_diameter_and_memory_overflow_are_refused(ti_cpu, monkeypatch):
    with pytest.raises(SSFInputError, match="gap .* above one grain diameter"):
        _sim([[0.0, 0.0], [D, 0.0]], B.BondParams(gap_m=1.01 * D))
    monkeypatch.setattr(B, "_available_bytes", lambda: 1000)
    x = np.array([[(i % 20) * D, (i // 20) * D] for i in range(200)])
    with pytest.raises(SSFInputError, match="bonds need .* free memory"):
        _sim(x, B.BondParams(), box=0.6)


def test_a_model_without_bonds_allocates_no_bond_field(ti_cpu):
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.0], [D, 0.0]])
    sim = Simulation(b.finalize((-0.05, -0.05), (0.05, 0.05)))
    assert not [k for k in sim.s.fields() if k.startswith("bonds.")]
    assert not [t for t in sim.terms if t.name == "bonds"]
    bonded, mod = _sim([[0.0, 0.0], [D, 0.0], [2 * D + 5e-4, 0.0]], B.BondParams())
    f = bonded.s.fields()
    assert f["bonds.ij"].shape == (2,) and f["bonds.kr"].shape == (2,)
    assert mod.nbytes() == 2 * B.BYTES_PER_BOND


# ------------------------------------------------------------------ scene and CLI

def test_bonds2d_scene_reports_aggregates_and_draws_classes(tmp_path, monkeypatch):
    import json
    import imageio.v3 as iio
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    over = {"n_particles": 60, "diameter": 0.12, "settle_time": 0.2, "premix_rotations": 0.0,
            "strength": 0.5, "rpm": 5.0}
    summ = run_scene("bonds2d", over, duration_s=0.2, out_dir=tmp_path / "run", frames=2, movie="none",
                     progress=False, log=lambda s: None)
    b = summ["results"]["bonds"]
    assert b["bonds_created"] >= 60 and b["bonds_alive"] + b["bonds_broken"] == b["bonds_created"]
    assert b["strength_mean_N"] == pytest.approx(0.5e-3, rel=0.05)          # mN -> N
    assert b["params"]["gap_m"] == 1e-3 and b["params"]["sd_fraction"] == 0.1  # mm -> m
    rows = np.genfromtxt(tmp_path / "run" / "metrics.csv", delimiter=",", names=True)
    assert rows["bonds_alive"][0] == b["bonds_created"]
    assert np.all(np.diff(rows["bonds_alive"]) <= 0)          # bonds never re-form
    tot = rows["bonds_frac_single"] + rows["bonds_frac_small"] + rows["bonds_frac_large"]
    np.testing.assert_allclose(tot, 1.0)
    assert b["final"]["frac_large"] == rows["bonds_frac_large"][-1]
    img = iio.imread(tmp_path / "run" / "frames" / "frame_00000.png")
    from ssf_taichi.io.render import HEADER_PX, LEGEND_PX
    img = img[HEADER_PX:img.shape[0] - LEGEND_PX]      # the picture, not the legend's swatches
    large = (B.CLASS_RGB[2] * 255 + 0.5).astype(int)
    assert np.any(np.all(np.abs(img[..., :3].astype(int) - large) <= 1, axis=-1))  # a red (large) aggregate
    assert (tmp_path / "run" / "plots" / "aggregates.png").is_file()
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["results"]["bonds"]["bonds_created"] == b["bonds_created"]


@pytest.mark.parametrize("kv, name", [("strength=-1", "strength"), ("strength=nan", "strength"),
                                       ("bond_gap=6", "bond_gap"), ("strength_sd=2", "strength_sd")])
def test_cli_refuses_bad_bond_input_with_status_2(tmp_path, kv, name):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "ssf_taichi", "scene", "bonds2d", "--set", kv, "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert name in r.stderr
    assert not (tmp_path / "o").exists()


def test_verify_bond_case_breaking_time_within_a_step(tmp_path):
    """`verify` case 'bonds' (smoke sweep, dt = t_b/10, /40, /100): every bond breaks, the
    breaking time is within one step of the analytic time (first order: detected on the step
    grid; measured 0.0100 at t_b/100) and the exit speed's phase mean is second order."""
    from ssf_taichi.verify import run_verify
    rep = run_verify(smoke=True, out_dir=tmp_path, cases=["bonds"], log=lambda s: None)
    c = rep["cases"]["bonds"]
    assert c["status"] == "ok", c.get("error")
    assert c["headline"]["all_broken"]
    for r in c["data"]["runs"]:
        n = c["data"]["t_b0_s"] / r["dt_s"]
        assert 0 < r["err_t_max"] <= (1.05 if n >= 40 else 1.2) / n   # within a step (+ the dynamics at t_b/10)
        assert 0 < r["err_t_mean"] <= 0.6 / n          # half a step on average: detection at the next step
    assert 0.8 < c["headline"]["order_t"] < 1.2
    assert 1.7 < c["data"]["order_v"]["pairwise"][-1] < 2.3
