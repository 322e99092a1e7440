"""The engine's structure: Model/State split, Verlet list, kernels, force terms, triggers, motions.

Each test asserts a property that a wrong implementation would break:
- both kernels are deterministic (two runs bitwise equal) and agree with each other to round-off;
- the Verlet list never misses a contact between rebuilds (forces with the list as it is equal
  forces after a forced rebuild, on a bed that moved for many steps);
- radii changed at run time take effect and are refused past the grid cell;
- a module adds a force term without touching the engine (constant external force: x = F t^2/2m);
- triggers fire at the steps and times they promise; motions move geometry as prescribed;
- the Model is frozen and its arrays read-only.
"""
import dataclasses
import functools

import numpy as np
import pytest

from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.walls import Plane

pytestmark = pytest.mark.usefixtures("ti_cpu")
D = WHEAT.d_p


def _bed(n_side=6, rotation=True, seed=3):
    """A small 3D heap on a floor with random velocities and spins (lagged estimate)."""
    rng = np.random.default_rng(seed)
    mat = WHEAT.with_(rotation=rotation)
    g = np.arange(n_side) * 1.02 * D
    x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T + [0, 0, 0.6 * D]
    x += rng.uniform(-0.005, 0.005, x.shape) * D
    b = ModelBuilder(3, mat)
    b.add_grains(x, v=rng.normal(0, 0.05, x.shape), w=rng.normal(0, 20, x.shape))
    b.add_wall(Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="floor"))
    return b.finalize((-3 * D, -3 * D, -D), ((n_side + 3) * D,) * 2 + ((n_side + 4) * D,))


@pytest.fixture(scope="module")
def bed():
    return _bed()


def _run(model, kernel, steps=600, **kw):
    from ssf_taichi.engine import Simulation
    sim = Simulation(model, kernel=kernel, **kw)
    sim.advance(steps)
    return sim.state(), sim


@pytest.mark.parametrize("kernel", ["serial", "parallel", "partitioned"])
def test_kernels_are_deterministic(bed, kernel):
    """Through full rebuilds (list repair off: the repair's own determinism is in
    tests/test_list_repair.py)."""
    a, sim = _run(bed, kernel, list_repair=False)
    b, _ = _run(bed, kernel, list_repair=False)
    assert sim.nl.builds[None] > 1                       # the list was rebuilt during the run
    for k in ("x", "v", "w"):
        np.testing.assert_array_equal(a[k], b[k])


def _cross_partition_pairs(sim) -> int:
    """Grain pairs of the list whose grains lie in different partitions (their reactions go
    through the ghost buffers); asserts that the partitioned kernel has one partition per
    thread of Taichi's pool."""
    from ssf_taichi import runtime
    from ssf_taichi.engine import MAX_PARTS
    assert sim.parts == min(runtime.current()["threads"], MAX_PARTS)
    home = sim.nl.home.to_numpy()[:sim.n]
    i, j = sim._grain_pairs()
    return int(np.count_nonzero(home[i] != home[j]))


@pytest.mark.parametrize("kernel", ["parallel", "partitioned"])
def test_serial_and_parallel_kernels_agree(bed, kernel):
    a, _ = _run(bed, "serial", 200)
    b, sim = _run(bed, kernel, 200)
    if kernel == "partitioned" and sim.parts > 1:
        assert _cross_partition_pairs(sim) > 10
    scale = np.abs(a["v"]).max()
    assert np.abs(a["v"] - b["v"]).max() < 1e-9 * scale
    assert np.abs(a["x"] - b["x"]).max() < 1e-12


def _paddle_bed():
    """The bed of `_bed` with a paddle of geometry particles turning through it (no walls
    moving): the parallel kernel moves geometry at the end of each step, the serial one at
    the start, so a timing slip shows as a different trajectory."""
    from ssf_taichi.walls import Rotation
    rng = np.random.default_rng(5)
    mat = WHEAT.with_(rotation=True)
    g = np.arange(6) * 1.02 * D
    x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T + [0, 0, 0.6 * D]
    x += rng.uniform(-0.005, 0.005, x.shape) * D
    c = 2.5 * 1.02 * D
    paddle = np.array([[c + k * 0.8 * D, c, 1.2 * D + m * 0.8 * D] for k in range(-4, 5) for m in range(4)])
    clear = np.linalg.norm(x[:, None] - paddle[None], axis=2).min(1) > 1.05 * D
    x = x[clear]
    b = ModelBuilder(3, mat)
    b.add_grains(x, v=rng.normal(0, 0.05, x.shape), w=rng.normal(0, 20, x.shape))
    b.add_wall(Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="floor"))
    b.add_geometry(paddle, radius=0.5 * D,
                   motion=b.add_motion(Rotation(center=(c, c, 0.0), omega=30.0, axis=(0.0, 0.0, 1.0))))
    return b.finalize((-3 * D, -3 * D, -D), (9 * D, 9 * D, 10 * D))


@pytest.mark.parametrize("kernel", ["parallel", "partitioned"])
def test_kernels_agree_with_moving_geometry(kernel):
    """A turning paddle stirs the heap: every kernel gives the serial one's trajectory to
    round-off (geometry velocity, contact with moving particles, rebuilds flagged by geometry
    motion; the partitioned kernel: reactions across partitions, geometry moved in shares)."""
    model = _paddle_bed()
    a, sa = _run(model, "serial", 400)
    b, sb = _run(model, kernel, 400)
    if kernel == "partitioned" and sb.parts > 1:
        assert _cross_partition_pairs(sb) > 10
    assert sa.nl.builds[None] > 2
    moved = np.abs(a["x"] - model.x).max()
    assert moved > 0.2 * D                              # the paddle did push grains
    scale = np.abs(a["v"]).max()
    assert np.abs(a["v"] - b["v"]).max() < 1e-8 * scale
    assert np.abs(a["x"] - b["x"]).max() < 1e-11
    np.testing.assert_allclose(sb.x.to_numpy()[sb.n:], sa.x.to_numpy()[sa.n:], rtol=0, atol=1e-15)


@pytest.mark.parametrize("kernel", ["serial", "parallel", "partitioned"])
def test_verlet_list_misses_no_contact_between_rebuilds(bed, kernel):
    from ssf_taichi.engine import Simulation
    sim = Simulation(bed, kernel=kernel)
    checked = 0
    for _ in range(12):
        sim.advance(37, check=False)
        stale = sim.compute_forces(rebuild=False)        # the list as the run left it
        fresh = sim.compute_forces(rebuild=True)         # rebuilt from the grid now
        scale = np.abs(fresh["f"]).max()
        np.testing.assert_allclose(stale["f"], fresh["f"], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(stale["tq"], fresh["tq"], rtol=0, atol=1e-12 * np.abs(fresh["tq"]).max())
        checked += 1
    assert checked == 12 and sim.nl.builds[None] > 3


def test_radius_change_at_run_time(bed):
    from ssf_taichi.engine import Simulation
    sim = Simulation(bed)
    sim.advance(1500)                                    # a heap with contacts
    f0 = sim.compute_forces()["f"]
    assert not np.allclose(f0[:, :2], 0.0)
    r = sim.state()["radius"] * 0.9                       # shrinking grains: fewer contacts
    sim.set_radius(r)
    assert np.allclose(sim.state()["radius"], r)
    f1 = sim.compute_forces()["f"]
    assert not np.allclose(f0, f1)
    with pytest.raises(SSFInputError, match="radius"):
        sim.set_radius(r * 1.5)                          # a diameter + skin above the cell
    with pytest.raises(SSFInputError, match="radius"):
        sim.set_radius(np.full_like(r, np.nan))


def test_module_adds_a_force_term_without_touching_the_engine():
    """A module returning an ExternalForce term: a free grain (no gravity) under a constant
    force F accelerates as x = F t^2 / (2 m) (leap-frog is exact for constant force at the
    sampled positions up to the half-step offset, x_n = F dt^2 n^2 / 2m + v0)."""
    from ssf_taichi.engine import Simulation
    from ssf_taichi.forces import ExternalForce
    from ssf_taichi.modules.base import PhysicsModule

    class Push(PhysicsModule):
        name = "push"

        def __init__(self):
            self.term = ExternalForce()

        def force_terms(self, model):
            return [self.term]

        def build(self, sim):
            self.term.set(np.array([[1e-4, 0.0]]))

    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.0]])
    mod = Push()
    b.add_module(mod)
    sim = Simulation(b.finalize((-0.05, -0.05), (0.1, 0.05)))
    n = 1000
    sim.advance(n)
    x = sim.state()["x"][0, 0]
    expect = 1e-4 / WHEAT.mass * sim.dt ** 2 * n * (n + 1) / 2   # sum of kicks, kick-drift
    assert x == pytest.approx(expect, rel=1e-12)
    assert x > 0


def test_triggers_fire_when_promised():
    from ssf_taichi.engine import Simulation
    from ssf_taichi.schedule import AtTimes, EverySeconds, EverySteps
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.0]])
    sim = Simulation(b.finalize((-0.05, -0.05), (0.05, 0.05)))
    seen = {"steps": [], "secs": [], "at": []}
    sim.schedule.add(EverySteps(7), lambda s: seen["steps"].append(s.step_count))
    sim.schedule.add(EverySeconds(100 * sim.dt), lambda s: seen["secs"].append(s.step_count))
    sim.schedule.add(AtTimes([33.4 * sim.dt, 250 * sim.dt]), lambda s: seen["at"].append(s.step_count))
    sim.advance(300)
    assert seen["steps"] == list(range(7, 301, 7))
    assert seen["secs"] == [100, 200, 300]
    assert seen["at"] == [34, 250]


def test_translation_motion_moves_geometry_as_prescribed():
    from ssf_taichi.engine import Simulation
    from ssf_taichi.motions import Rotation, Translation
    u = (0.01, 0.0)
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.03]])
    k = b.add_motion(Translation(u))
    b.add_geometry([[0.0, 0.0], [D, 0.0]], motion=k)
    k2 = b.add_motion(Rotation((0.0, 0.0), omega=2.0))
    b.add_geometry([[2 * D, 0.0]], motion=k2)
    sim = Simulation(b.finalize((-0.05, -0.05), (0.05, 0.05)))
    sim.advance(500)
    sim.refresh()
    g = sim.state()["geom_x"]
    t = sim.t
    np.testing.assert_allclose(g[:2], np.array([[0.0, 0.0], [D, 0.0]]) + np.array(u) * t, atol=1e-15)
    np.testing.assert_allclose(g[2], [2 * D * np.cos(2.0 * t), 2 * D * np.sin(2.0 * t)], atol=1e-15)


def test_model_is_frozen(bed):
    with pytest.raises(dataclasses.FrozenInstanceError):
        bed.dim = 2
    with pytest.raises(ValueError):
        bed.x[0, 0] = 1.0
    other = dataclasses.replace(bed, material=bed.material.with_(mu_pp=0.3))
    assert other.material.mu_pp == 0.3 and bed.material.mu_pp == WHEAT.mu_pp


def test_user_dt_above_a_module_limit_is_refused():
    from ssf_taichi.engine import Simulation
    from ssf_taichi.modules.base import PhysicsModule

    class Stiff(PhysicsModule):
        name = "stiff"

        def build(self, sim):
            pass

        def dt_limit(self, material):
            return 1e-6

    b = ModelBuilder(2, WHEAT)
    b.add_grains([[0.0, 0.0]])
    b.add_module(Stiff())
    model = b.finalize((-0.05, -0.05), (0.05, 0.05))
    with pytest.raises(SSFInputError, match="physics module"):
        Simulation(model, dt=1e-5)
    assert Simulation(model).dt <= 0.5e-6


@pytest.mark.parametrize("kernel", ["serial", "parallel", "partitioned"])
def test_head_on_approach_is_caught_by_the_skin_criterion(kernel):
    """Two grains start with a surface gap of 1.5 skins, outside each other's list, and fly at
    each other (no gravity): the list must be rebuilt before they touch (each may move at most
    skin / 2 between builds), so the collision is the same as with a list rebuilt every step
    (skin 0), to round-off. A criterion of a full skin would let them overlap unseen."""
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    skin = 0.15 * D
    gap = 1.5 * skin
    b.add_grains([[0.0, 0.0], [D + gap, 0.0]], v=[[0.05, 0.0], [-0.05, 0.0]])
    model = b.finalize((-0.02, -0.02), (0.03, 0.02))
    # no guard checks during the run: a check rebuilds the list too and would hide a late rebuild
    ref = Simulation(model, kernel=kernel, skin=0.0, check_every=10 ** 9)
    sim = Simulation(model, kernel=kernel, skin=skin, check_every=10 ** 9)
    n = int(round(0.03 / ref.dt))                     # through the whole collision
    ref.advance(n, check=False)
    sim.advance(n, check=False)
    # the lists were redone after the first build: rebuilt, or (serial, partitioned) the
    # grains' own lists repaired
    assert sim.nl.builds[None] + sim.nl.repairs[None] >= 2
    assert (sim.nl.repairs[None] > 0) == sim.nl.repair_on
    a, c = ref.state(), sim.state()
    assert a["v"][0, 0] < 0 < a["v"][1, 0]            # they bounced
    np.testing.assert_allclose(c["x"], a["x"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(c["v"], a["v"], rtol=0, atol=1e-14)


def test_per_contact_viscous_coefficient_at_tiny_rates():
    """Grains of different masses use the per-contact viscous coefficient
    gamma (1 - e^-x) / x (contact.viscous_coefficient); at x ~ 1e-7 the code's series branch
    must agree with the exact value to 1e-10 (a sign slip in the series shows at 1e-7)."""
    import math
    from ssf_taichi.engine import Simulation
    from ssf_taichi.material import BED_FACTOR
    gamma = 1e-6                                         # kg/s: tiny rate, x ~ 3e-7
    mat = WHEAT.with_(gamma_pw=gamma, mu_pw=10.0, tangential_integrator="exponential",
                      velocity_estimate="lagged")
    masses = [mat.mass, 2 * mat.mass]
    x = np.array([[0.0, mat.radius * 0.999], [4 * D, mat.radius * 0.999]])
    b = ModelBuilder(2, mat, gravity=0.0)
    b.add_grains(x, v=[[1e-3, 0.0], [1e-3, 0.0]], mass=masses)
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
    sim = Simulation(b.finalize((-0.02, -0.01), (0.05, 0.02)))
    assert not sim.uniform_mass
    f = sim.compute_forces()["f"]
    for k, m in enumerate(masses):
        xk = BED_FACTOR[False] * gamma / m * sim.dt
        assert 1e-8 < xk < 1e-6
        g_eff = gamma * -math.expm1(-xk) / xk
        assert f[k, 0] == pytest.approx(-g_eff * 1e-3, rel=1e-10, abs=0.0)


@functools.lru_cache(maxsize=None)
def _saved_run(kernel):
    """(model, fields and host values of the state at step 150, state at step 300) of one run
    of the paddle bed with `kernel` (one compilation per kernel for the cases below)."""
    from ssf_taichi.engine import Simulation
    model = _paddle_bed()
    sim = Simulation(model, kernel=kernel)
    sim.advance(150)
    fields, host = sim.export_state()
    fields = {k: np.array(v, copy=True) for k, v in fields.items()}
    sim.advance(150)
    return model, fields, dict(host), sim.state()


@pytest.mark.parametrize("saved,resumed,flags", [("parallel", "serial", "parallel"), ("serial", "parallel", "serial"),
                                                 ("parallel", "serial", "serial"),
                                                 ("partitioned", "parallel", "partitioned"),
                                                 ("serial", "partitioned", "serial"),
                                                 ("partitioned", "partitioned", "partitioned")])
def test_checkpoint_of_one_kernel_resumes_on_the_other(saved, resumed, flags):
    """A run checkpointed with one kernel (one thread count) resumes with the other: what only
    the saved kernel builds is skipped, the list is rebuilt, and the run follows to round-off.
    flags: the kernel the checkpoint names (older runs restored a serial checkpoint's flags onto
    a parallel simulation, so their checkpoints name the serial kernel beside parallel buffers)."""
    from ssf_taichi.engine import Simulation
    model, fields, host, a = _saved_run(saved)
    if saved == resumed == "partitioned":   # as if saved with 4 threads: 4 partitions
        host = dict(host, parts=("plain", 4))
        host.update({k: ("plain", 4) for k in host if k.endswith(".parts") or k.endswith(".ghost")})
        fields = dict(fields)
        for k in [k for k in fields if k.endswith(".gf") or k.endswith(".gt")]:
            fields[k] = np.concatenate([fields[k]] * 3)
        fields = {k: (np.zeros(5, np.int32) if k.endswith("nl.bounds") else np.zeros(4, np.int32) if k.endswith(".gmax") else v)
                  for k, v in fields.items()}
    if flags != saved:
        host = dict(host, kernel=("plain", flags), serial=("plain", flags == "serial"))
        host.update({k: ("plain", flags != "serial") for k in host if k == "nl.reverse" or k.endswith(".gather")})
    # a checkpoint that stored the list repair's switch as a value (the first version of the
    # repair did) restores: the switch is derived from the list's own layout now
    host = dict(host, **{"nl.repair_on": ("plain", True)})
    other = Simulation(model, kernel=resumed)
    other.import_state(fields, host)
    assert other.kernel == resumed and other.serial == (resumed == "serial")
    # the list repair is the kernel's own: a serial checkpoint does not switch it on for the
    # parallel kernel's reverse lists
    assert other.nl.repair_on == (resumed != "parallel")
    assert other.step_count == 150
    other.advance(150)
    b = other.state()
    assert np.abs(a["x"] - model.x).max() > 0.1 * D
    assert np.abs(a["v"] - b["v"]).max() < 1e-8 * np.abs(a["v"]).max()
    assert np.abs(a["x"] - b["x"]).max() < 1e-11


def test_checkpoint_without_the_repair_buckets_rebuilds_the_list():
    """A checkpoint of an older version, written before the list repair kept its grains in
    buckets, may hold a repair pending with no buckets to take it from: restored, the list is
    rebuilt (a repair would find none of the grains). A complete checkpoint is restored as
    it is, with no build (the bit-for-bit resume)."""
    from ssf_taichi.engine import Simulation
    model, fields, host, a = _saved_run("serial")
    whole = Simulation(model, kernel="serial")
    whole.import_state(fields, host)
    assert whole.nl.rebuild[None] == 0
    whole.advance(150)
    np.testing.assert_array_equal(whole.state()["x"], a["x"])
    old = {k: v for k, v in fields.items() if k not in ("nl.mv", "nl.n_mv")}
    assert len(old) == len(fields) - 2
    other = Simulation(model, kernel="serial")
    other.import_state(old, host)
    assert other.nl.rebuild[None] == 1
    other.advance(150)
    b = other.state()
    assert np.abs(a["x"] - b["x"]).max() < 1e-11


def test_partitions_cover_the_grains_in_balanced_ranges(bed):
    """The partitioned kernel's partitions are contiguous ranges that cover every grain once
    (bounds from 0 to N, home[i] the range holding i) and split the force work evenly: each
    holds within two grains' work of its share (VerletList.cost)."""
    from ssf_taichi.engine import Simulation
    from ssf_taichi.neighbours import COST_GRAIN, COST_TOUCH
    sim = Simulation(bed, kernel="partitioned")
    sim.advance(50)
    n, p = sim.n, sim.parts
    bounds = sim.nl.bounds.to_numpy()
    assert bounds[0] == 0 and bounds[-1] == n and np.all(np.diff(bounds) >= 0)
    home = sim.nl.home.to_numpy()[:n]
    np.testing.assert_array_equal(home, np.searchsorted(bounds, np.arange(n), side="right") - 1)
    work = (COST_GRAIN + sim.nl.n_nbr.to_numpy()[:n] + sim.nl.n_gnbr.to_numpy()[:n]
            + COST_TOUCH * sim.nl.n_touch.to_numpy()[:n])
    share = np.add.reduceat(work, bounds[:-1]) if p > 1 else np.array([work.sum()])
    assert np.abs(share - work.sum() / p).max() <= 2 * work.max()
    # n_touch counts the pairs that touch now (the list also holds pairs within the skin)
    i, j = sim._grain_pairs()
    x, r = sim.x.to_numpy()[:n], sim.radius.to_numpy()[:n]
    touching = np.linalg.norm(x[i] - x[j], axis=1) < r[i] + r[j]
    assert 0 < touching.sum() < len(i)


def test_default_kernel_follows_size_threads_and_terms():
    """On a multi-core CPU the default is the partitioned kernel from PARTITIONED_ABOVE grains,
    the serial one below; a scene with a force term that does not work grain by grain (bonds)
    gets the parallel kernel from PARALLEL_ABOVE, and asking it for 'partitioned' is refused
    naming the kernel and what is allowed."""
    from ssf_taichi import runtime
    from ssf_taichi.engine import PARALLEL_ABOVE, PARTITIONED_ABOVE, Simulation
    from ssf_taichi.modules.bonds import BondModule, BondParams
    if runtime.current()["threads"] < 2:
        pytest.skip("needs a CPU thread pool of two or more")

    def lattice(n, *modules):
        k = int(np.ceil(n ** (1 / 3)))
        g = (np.arange(k) + 0.5) * 1.05 * D
        x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T[:n]
        b = ModelBuilder(3, WHEAT)
        b.add_grains(x)
        for m in modules:
            b.add_module(m)
        return b.finalize((0.0,) * 3, (k * 1.05 * D,) * 3)

    assert Simulation(lattice(PARTITIONED_ABOVE)).kernel == "partitioned"
    assert Simulation(lattice(PARTITIONED_ABOVE - 1)).kernel == "serial"
    bonded = lattice(PARALLEL_ABOVE, BondModule(BondParams(0.02, 0.1, gap_m=0.1 * D)))
    assert Simulation(bonded).kernel == "parallel"
    with pytest.raises(SSFInputError, match="kernel 'partitioned'.*bonds.*allowed: kernel 'serial' or 'parallel'"):
        Simulation(bonded, kernel="partitioned")


def test_a_barrier_that_times_out_stops_the_run_with_an_error(bed):
    """If the partitions ever ran one after another (not side by side), a barrier would wait
    for ever: it gives up after a limit of polls and the run stops with a SimulationError that
    says what to do, instead of hanging (the limit lowered to one poll here)."""
    from ssf_taichi.engine import Simulation
    from ssf_taichi.errors import SimulationError
    sim = Simulation(bed, kernel="partitioned")
    if sim.parts < 2:
        pytest.skip("needs a CPU thread pool of two or more")
    sim.advance(10)
    sim._spin_limit[None] = 0
    with pytest.raises(SimulationError, match="partitions did not run side by side.*kernel 'serial' or 'parallel'"):
        sim.advance(2000)


def test_partitioned_warmup_compiles_without_a_step(bed):
    """The integrator contract: warmup() compiles what steps() runs without advancing (the
    partitioned kernel launched for zero steps); the first real steps then follow the serial
    kernel's to round-off."""
    from ssf_taichi.engine import Simulation
    sim = Simulation(bed, kernel="partitioned")
    x0 = sim.state()["x"]
    assert sim.warmup() > 0
    assert sim.step_count == 0
    np.testing.assert_array_equal(sim.state()["x"], x0)
    sim.advance(20)
    ref = Simulation(bed, kernel="serial")
    ref.advance(20)
    assert np.abs(sim.state()["x"] - ref.state()["x"]).max() < 1e-13
