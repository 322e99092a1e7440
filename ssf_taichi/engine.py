"""DEM engine: a Simulation = frozen Model + State + force terms + integrator + schedule.

Contract: `Simulation(model, dt=None, unsafe=False, kernel=None, integrator=None, ...)`
  - allocates the `State` (state.py) for the grains and geometry particles of `model`, the cell
    grid and the Verlet list (neighbours.py), binds the force terms (forces.py: grain pairs,
    geometry particles, walls, then every term a module adds) and the integrator
    (integrators.py: LeapFrog by default, FrozenBed or Replay for post-processing), then builds
    the model's physics modules (only those) and schedules them (schedule.py);
  - `advance(n_steps)` runs n steps: each step moves the geometry particles to their prescribed
    positions at t (velocity over the step (x(t+dt) - x(t)) / dt), rebuilds the Verlet list if a
    particle moved more than skin / 2 (a grain that did only has its own list repaired with the
    serial and partitioned kernels unless `list_repair=False`: neighbours.py), sets F = m g,
    sums the force terms and integrates;
    module updates and guard checks fire on their triggers between steps;
  - `kernel='serial'` runs many steps in one serial kernel launch (each pair once, reactions
    stored directly); `'parallel'` one launch of two parallel loops per step (forces grain by
    grain, each pair once, its value kept in a compact per-pair slot; then reactions gathered
    through the reverse list and the kick-drift: no atomics on forces, so results are
    reproducible bit for bit at any thread count; the GPU kernel); `'partitioned'` (CPU) many
    steps in one launch of one task per thread, each owning a contiguous range of grains
    (balanced by force work at each list build): its forces with reactions stored directly or,
    for a partner in a later range, into a ghost buffer; a barrier; ghosts gathered, kick-drift
    and its share of the geometry; a barrier (docs/model.md 1.7). All three are deterministic
    (the partitioned one for a given thread count); the default is chosen by arch, threads,
    size and force terms (PARTITIONED_ABOVE, PARALLEL_ABOVE).
  - Every `check_every` steps (and at the end of each `advance`) the guards run: NaN/inf,
    overlap above `overlap_limit` x contact distance (tracked every step by the contact terms
    unless `track_overlap=False`, else seen at the checks only), kinetic-energy
    runaway, a particle outside the grid box, grid-cell overflow (both for the positions as
    they are), neighbour-list overflow (at the last build); a check does only the
    list upkeep the next step would do, so it leaves the run's state as it was; each raises
    `SimulationError` naming step, time and particle. Contact statistics (viscous share) are
    computed in the guard pass only, never in the step.
  - every `reorder_every` steps (default on the CPU: REORDER_EVERY from REORDER_ABOVE grains,
    when every module allows it) the grains are sorted in memory by grid cell (reorder.py) if
    that brings neighbours REORDER_GAIN times closer in memory than they are; `order` maps
    memory slots to grain ids and every host read and write goes through it (`state()`,
    `grain_array()`, `to_ids()` / `to_slots()`, `set_*`, error messages).
dt is a kernel argument (no recompilation per dt); material coefficients are compile-time
constants. `state()` returns numpy copies in grain-id order; `compute_forces()` evaluates F and
torques only.
"""

import math
import time

import numpy as np
import taichi as ti

from . import runtime
from .constants import SKIN_FRACTION
from .errors import SimulationError, SSFInputError
from .forces import GeometryContacts, PairContacts, WallContacts
from .grid import CellGrid
from .integrators import LeapFrog
from .material import choose_dt
from .neighbours import PART_STRIDE, VerletList
from .schedule import EverySeconds, EverySteps, Schedule
from .state import State

KERNELS = ("serial", "parallel", "partitioned")
#: on a multi-core CPU the partitioned kernel is the default from this many grains when every
#: force term works grain by grain (else the parallel kernel from PARALLEL_ABOVE). Measured on
#: the 2-core machine (benchmarks/dem_throughput.py --kernels serial partitioned --threads 2,
#: steps/s serial / partitioned): box 300 6.0e4 / 2.5e4, box 1000 1.8e4 / 3.1e4, drum2d
#: N = 1137 2.23e4 / 2.77e4, box 10k 2251 / 3682, box 36k 595 / 1016, mixer case 1 996 / 1695,
#: thesis drum3d 374 / 682. In a real run (advance in chunks of the metrics and frame cadence,
#: guards every 200 steps) each launch and check costs the partitioned kernel more: drum2d
#: (rpm 5, from its settled bed) ran 1.04e4 against 1.38e4 serial in chunks of 178 steps and
#: its README job took 250 s of DEM against 62 s, while the mixer case 1 ran 1012 against 722;
#: so below 10 000 grains the serial kernel stays
PARTITIONED_ABOVE = 10000
#: on a multi-core CPU the parallel kernel is the default from this many grains. Measured on the
#: 2-core reference machine (benchmarks/dem_throughput.py --threads 2, serial / parallel
#: steps/s): drum2d N = 1137 2.2e4 / 4.5e3, box 10k 2219 / 1658, box 36k 576 / 704, box 100k
#: 216 / 271, thesis drum3d 387 / 460: each parallel loop costs a thread-pool round trip of
#: ~50-100 us with 2 threads, which only large beds repay; GPUs always run the parallel kernel
PARALLEL_ABOVE = 20000
#: the grains' memory order is checked (reorder.py) every REORDER_EVERY steps from this many
#: grains on (a mixed bed in random order costs 1.35x at 1.3e4 grains, 1.7x at 3.6e4 and 2.5x
#: at 1e5 per grain-step; below a few thousand grains the arrays stay in the caches anyway)
REORDER_ABOVE = 4000
#: steps between checks: a grain moves a fraction of a cell in this many steps, and one
#: reordering costs about as much as 5 steps (numpy sort and a copy of each per-grain field;
#: 8.5 ms at 3.6e4 grains, 29 ms at 1e5, 0.44 s at 1e6), so at most 0.5 % of the run
REORDER_EVERY = 1000
#: the periodic check reorders when the cell order brings neighbours this many times closer in
#: memory (reorder.spread): a poured bed's fill order (ratio 1.02 on a settled box) is kept, a
#: mixed one is reordered (3.7 after 0.45 rotations of the thesis drum, 30 shuffled)
REORDER_GAIN = 1.5
#: every force-kernel variant the engine offers, as Simulation keyword arguments (tests run each)
KERNEL_VARIANTS = tuple(dict(kernel=k) for k in KERNELS)
#: neighbour-list capacities per grain (half list j > i, so up to a full neighbourhood)
CAP_PAIRS = {2: 12, 3: 24}
CAP_GEOMETRY = {2: 10, 3: 20}
#: a partitioned-kernel barrier gives up after this many polls (tens of seconds; a step's
#: imbalance is milliseconds): Taichi ran the partitions one after another, not side by side
BARRIER_SPINS = 2 ** 30
#: most partitions of the partitioned kernel (one per thread up to this): each partition but
#: the last keeps a ghost buffer of N forces and torques (48 B per grain in float64 3D)
MAX_PARTS = 8


class _EveryChunk:
    """Trigger for modules without an interval: after every step chunk."""
    def steps_until(self, sim):
        return None

    def due(self, sim):
        return True

    def fired(self, sim):
        pass


@ti.data_oriented
class Simulation:
    #: the kernel's name and flag: a checkpoint of the other kernel keeps this run's
    #: (checkpoint.restore; the lists and force terms name their own kernel-specific parts)
    KERNEL_SPECIFIC = ("kernel", "serial", "parts")

    def __init__(self, model, dt: float | None = None, unsafe: bool = False,
                 kernel: str | None = None, integrator=None, check_every: int = 200,
                 overlap_limit: float = 0.5, energy_limit_J: float | None = None,
                 skin: float | None = None, neighbour_capacity: int | None = None,
                 geometry_capacity: int | None = None,
                 track_overlap: bool = True, reorder_every: int | None = None,
                 list_repair: bool = True):
        self.model = model
        mat = model.material
        self.material = mat
        self.dim = d = model.dim
        self.n = model.n_grains
        self.ng = model.n_geometry
        self.nt = self.n + self.ng
        self.dt, self.limits = choose_dt(mat, dt, unsafe)
        extra = [e for e in (m.dt_limit(mat) for m in model.modules) if e]
        if extra:
            if dt is None:
                self.dt = min([self.dt] + [0.5 * e for e in extra])
            elif dt > min(extra) and not unsafe:
                raise SSFInputError(f"dt = {dt:.4g} s is above the limit {min(extra):.4g} s of a "
                                    "physics module of this scene; allowed: 0 < dt <= "
                                    f"{min(extra):.4g} s, or pass --unsafe")
        self.unsafe = unsafe
        self.rotation = bool(mat.rotation)
        self.spin_n = 1 if d == 2 else 3
        arch = runtime.current()["arch"]
        threads = runtime.current().get("threads") or 1
        # the modules' force terms first: the partitioned kernel runs only per-grain terms
        module_terms = [t for m in model.modules for t in m.force_terms(model)]
        loop_terms = [t.name for t in module_terms if not t.per_grain]
        if kernel is None:
            if arch != "cpu":
                kernel = "parallel"
            elif threads > 1 and not loop_terms and self.n >= PARTITIONED_ABOVE:
                kernel = "partitioned"
            elif threads > 1 and self.n >= PARALLEL_ABOVE:
                kernel = "parallel"
            else:
                kernel = "serial"
        if kernel not in KERNELS:
            raise SSFInputError(f"kernel must be one of {', '.join(KERNELS)}; got {kernel!r}")
        if kernel == "partitioned" and (arch != "cpu" or loop_terms):
            raise SSFInputError("kernel 'partitioned' runs on the CPU with force terms that work "
                                "grain by grain only; this scene has "
                                + (f"the terms {', '.join(loop_terms)}" if loop_terms else f"arch {arch!r}")
                                + "; allowed: kernel 'serial' or 'parallel'")
        self.kernel = kernel
        self.serial = kernel == "serial"
        # partitions of the partitioned kernel: one per thread of Taichi's pool up to MAX_PARTS
        # (each runs as its own task and they meet at barriers, so never more than threads)
        self.parts = min(int(threads), MAX_PARTS) if kernel == "partitioned" else 0
        self.check_every = int(check_every)
        self.overlap_limit = float(overlap_limit)
        self.real = real = runtime.real()
        predicted = mat.velocity_estimate in ("predicted", "predicted_all")
        self.s = s = State(model, real, predicted, self.rotation,
                           mat.velocity_estimate == "predicted_all")
        self.predicted = predicted
        # memory order of the grains: slot k holds grain order[k] (None: the Model's order)
        self.order = None
        # flat aliases: modules and analysis read sim.x, sim.radius, ...
        for k in ("x", "v", "f", "radius", "inv_mass", "tag", "w", "tq", "inv_inertia", "v_est",
                  "ov_track"):
            setattr(self, k, getattr(s, k))
        rmax = float(max(np.max(model.radius, initial=0.0), np.max(model.geom_radius, initial=0.0),
                         mat.radius))
        # default skin: SKIN_FRACTION of a diameter, or what the model's cell leaves (a scene
        # that chose a smaller cell keeps its cell and capacity; skin 0 rebuilds every step)
        self.skin = (float(skin) if skin is not None
                     else max(0.0, min(SKIN_FRACTION * 2 * rmax, model.cell_size - 2 * rmax)))
        if not self.skin >= 0:
            raise SSFInputError(f"skin must be >= 0 m; got {skin}")
        self.grid = self._make_grid(model, rmax)
        # viscous friction coefficient over a step (pairs, walls), kg/s: one value per step
        # when every grain has the same mass (the usual case), else computed per contact
        self.uniform_mass = bool(self.n == 0 or np.all(model.mass == model.mass[0]))
        self.gamma_eff = ti.field(real, 2)
        self._gamma_dt = None
        cap = neighbour_capacity or CAP_PAIRS[d]
        # geometry list capacity: the argument, else the model's (dense geometry sheets: the
        # helical blade), else the default
        gcap = (geometry_capacity or model.info.get("geometry_capacity") or CAP_GEOMETRY[d]) if self.ng else 1
        self.nl = VerletList(s, self.grid, self.skin, cap, gcap,
                             reverse=kernel == "parallel", partitions=self.parts,
                             repair=list_repair)
        self.terms = [PairContacts(gather=kernel == "parallel", ghost=self.parts)]
        if self.ng:
            self.terms.append(GeometryContacts(normal_only=bool(model.info.get("geometry_normal_only"))))
        if model.walls:
            self.terms.append(WallContacts(model.walls))
        self.terms += module_terms
        self.track_overlap = bool(track_overlap)
        for term in self.terms:
            if hasattr(term, "track_overlap"):
                term.track_overlap = self.track_overlap
            term.bind(self)
        self.grain_terms = [t for t in self.terms if t.per_grain]
        self.loop_terms = [t for t in self.terms if not t.per_grain]
        # motion poses at t and t + dt (at most 2 components: cos/sin of a rotation)
        self.poses = ti.Vector.field(2, ti.f64, (max(len(model.motions), 1), 2))
        # partitioned kernel: barrier counter, steps done by a launch, stalled barrier flag,
        # polls before a barrier gives up
        self._bar = ti.field(ti.i32, ())
        self._done = ti.field(ti.i32, ())
        self._stall = ti.field(ti.i32, ())
        self._spin_limit = ti.field(ti.i32, ())
        self._spin_limit[None] = BARRIER_SPINS
        # diagnostics
        self.nan_idx = ti.field(ti.i32, ())
        self.ke = ti.field(ti.f64, ())
        self.vmax2 = ti.field(ti.f64, ())
        self.max_ov = ti.field(ti.f64, ())
        self.max_ov_idx = ti.field(ti.i32, ())
        self.vmax_idx = ti.field(ti.i32, ())
        self.n_tan = ti.field(ti.i64, ())
        self.n_visc = ti.field(ti.i64, ())
        self.step_count = 0
        self.t0 = 0.0
        self.positions_version = 0
        self.reorders = 0           # memory reorderings done by this Simulation (reorder.py)
        self.last_diag = None
        self.energy_limit_J = energy_limit_J if energy_limit_J else self._default_energy_limit()
        self.integrator = integrator if integrator is not None else LeapFrog()
        self.integrator.bind(self)
        self.frozen = not self.integrator.moves_grains
        for m in model.modules:
            m.build(self)
        for m in model.modules:
            m.initialize(self)
        self.schedule = Schedule()
        for m in model.modules:
            if not m.updates:
                continue   # nothing to do between steps (its force term runs in the step)
            trig = EverySeconds(m.interval_s) if m.interval_s else _EveryChunk()
            self.schedule.add(trig, self._module_action(m), name=m.name)
        if self.frozen:
            ivs = [m.interval_s for m in model.modules if m.interval_s]
            self.check_every = max(1, int(round(min(ivs) / self.dt))) if ivs else 1000
        self._guard_trigger = self.schedule.add(EverySteps(self.check_every), lambda sim: sim.check(),
                                                name="guards")
        self.reorder_every = self._reorder_interval(reorder_every)
        self._next_reorder = 0

    def _reorder_interval(self, every) -> int:
        """Steps between reorderings by cell (0: never): the argument, else REORDER_EVERY from
        REORDER_ABOVE grains when the grains move and every module allows it."""
        blocked = [m.name for m in self.model.modules if not getattr(m, "reorderable", False)]
        if every is None:   # on the CPU only: the host sort would cost a GPU a device round trip
            cpu = runtime.current()["arch"] == "cpu"
            return REORDER_EVERY if (cpu and self.n >= REORDER_ABOVE and not self.frozen and not blocked) else 0
        if not (isinstance(every, (int, np.integer)) and every >= 0):
            raise SSFInputError(f"reorder_every must be an integer >= 0 steps (0: never); got {every!r}")
        if every and (blocked or self.frozen):
            why = (f"the module(s) {', '.join(blocked)} keep grain indices of their own"
                   if blocked else "the grains of this run do not move")
            raise SSFInputError(f"reorder_every = {every}: {why}; allowed: reorder_every = 0")
        return int(every)

    # -- set-up -------------------------------------------------------------------------
    def _make_grid(self, model, rmax):
        """Cell grid whose cells hold the list cut-off 2 r_max + skin, over the model's box."""
        h0 = model.cell_size
        h = max(h0, 2 * rmax + self.skin)
        lo = [c + h0 - h for c in model.lo]
        hi = [c - h0 + h for c in model.hi]
        cap = int(model.cell_capacity * math.ceil((h / h0) ** self.dim))
        return CellGrid(lo, hi, h, self.nt, cap)

    def _module_action(self, m):
        def act(sim):
            sim.refresh()
            m.update(sim, sim.t, m.interval_s if m.interval_s else sim.dt)
        return act

    def _default_energy_limit(self) -> float:
        m = self.model
        if self.n == 0:
            return math.inf
        g = abs(m.gravity[-1])
        height = m.hi[-1] - m.lo[-1]
        span = float(np.linalg.norm(np.asarray(m.hi) - np.asarray(m.lo)))
        speeds = [0.0]
        for mot in list(m.motions) + [getattr(w, "rotation", None) for w in m.walls]:
            if mot is not None and hasattr(mot, "omega"):
                speeds.append(abs(mot.omega) * span)
        v0 = float(np.sqrt((m.v ** 2).sum(1)).max(initial=0.0))
        vs = max(speeds)
        # floor: 1 m/s per grain, so that releasing an accepted initial overlap without gravity
        # or motion is not taken for a blow-up
        per_mass = g * height + 0.5 * v0 ** 2 + 0.5 * vs ** 2 + 0.5 * 1.0 ** 2
        return 10.0 * float(m.mass.sum()) * per_mass

    # -- device functions -----------------------------------------------------------------
    @ti.func
    def _set_poses(self, t, dt):
        """Each motion's pose at t and t + dt (a rotation's cos/sin), once per step."""
        for q in ti.static(range(len(self.model.motions))):
            self.poses[q, 0] = self.model.motions[q].pose(t)
            self.poses[q, 1] = self.model.motions[q].pose(t + dt)

    @ti.func
    def _place_geometry(self, g, dt):
        """Geometry particle g to its position at the poses' t, velocity over the step."""
        s = self.s
        ref = s.geom_ref[g]
        k = s.geom_motion[g]
        p0 = ref
        p1 = ref
        for q in ti.static(range(len(self.model.motions))):
            if k == q:
                p0 = self.model.motions[q].place(self.poses[q, 0], ref)
                p1 = self.model.motions[q].place(self.poses[q, 1], ref)
        s.x[self.n + g] = p0
        s.v[self.n + g] = (p1 - p0) / dt
        self.nl.flag_moved(self.n + g, p0)

    @ti.func
    def _move_geometry(self, t, dt):
        """Geometry particles to their positions at t, velocity over the step."""
        self._set_poses(t, dt)
        for g in range(self.ng):
            self._place_geometry(g, dt)

    @ti.func
    def _clear_grain(self, i):
        s = self.s
        s.f[i] = ti.Vector(self.model.gravity, dt=self.real) / s.inv_mass[i]
        if ti.static(self.rotation):
            s.tq[i] = ti.zero(s.tq[i])

    @ti.func
    def _clear_forces(self):
        for i in range(self.n):
            self._clear_grain(i)

    @ti.func
    def _forces(self, t, dt):
        self._clear_forces()
        for term in ti.static(self.terms):
            term.apply(t, dt)

    @ti.func
    def _step_body(self, t, dt):
        if ti.static(self.ng > 0):
            self._move_geometry(t, dt)
        if ti.static(self.serial):
            self.nl.repair()       # both run only when flagged (empty loops otherwise)
            self.nl.build(False)
        self._forces(t, dt)
        self.integrator.update(dt)

    @ti.kernel
    def _rebuild_kernel(self, t: ti.f64, dt: ti.f64, geometry: ti.i32):
        """Geometry to time t (if `geometry`) and the list repaired or rebuilt if flagged, in its
        own launch: for the parallel and partitioned kernels (only when flagged: each parallel
        loop costs a thread-pool round trip even when empty, ~70 us with 2 threads here), for
        `refresh` and for the guards' upkeep (`_maintain_lists`)."""
        if ti.static(self.ng > 0):
            if geometry:
                self._move_geometry(t, dt)
        self.nl.repair()
        self.nl.build(True)

    @ti.kernel
    def _geometry_kernel(self, t: ti.f64, dt: ti.f64):
        """Geometry particles to time t (the parallel kernel's steps leave them at the next
        step's time)."""
        self._move_geometry(t, dt)

    @ti.kernel
    def _step_parallel(self, t: ti.f64, dt: ti.f64):
        """One step in two parallel loops (each loop costs a thread-pool round trip, ~50-100 us
        with 2 CPU threads, a launch on a GPU): forces grain by grain (every per-grain term),
        then reactions gathered, kick-drift and the geometry moved on to t + dt. Geometry must
        be at t on entry (LeapFrog.steps). Terms without `per_grain` keep their own loops."""
        for i in range(self.n):
            self._clear_grain(i)
            for term in ti.static(self.grain_terms):
                term.add_grain(i, t, dt)
        for term in ti.static(self.loop_terms):
            term.apply(t, dt)
        if ti.static(self.ng > 0):
            self._set_poses(t + dt, dt)
        for k in range(self.n + self.ng):
            if k < self.n:
                for term in ti.static(self.grain_terms):
                    term.finish_grain(k)
                self.integrator.update_grain(k, dt)
            else:
                if ti.static(self.ng > 0):
                    self._place_geometry(k - self.n, dt)

    @ti.func
    def _barrier(self):
        """Wait until every partition has arrived (a spin on a sequentially consistent atomic
        counter: what each partition wrote before it is visible to all after it)."""
        target = (ti.atomic_add(self._bar[None], 1) // self.parts + 1) * self.parts
        spins = 0
        while ti.atomic_add(self._bar[None], 0) < target:
            spins += 1
            if spins > self._spin_limit[None]:   # a partner that never comes: the host raises
                self._stall[None] = 1
                break

    @ti.kernel
    def _steps_partitioned(self, t0: ti.f64, dt: ti.f64, n_steps: ti.i32):
        """Up to n_steps steps in one launch, one task per partition (a contiguous range of
        grains, balanced by force work at each list build, VerletList.cost): forces of its own
        grains (each pair once; a reaction on a grain of a later partition goes into this
        partition's ghost buffer), a barrier, its grains' ghost reactions gathered and the
        kick-drift, its share of the geometry moved on, a barrier; a list repair if a grain
        asked for one (task 0, between two barriers). Stops early when the list must be rebuilt;
        the steps done are left in `_done`. Geometry must be at t0 on entry."""
        self._bar[None] = 0
        self._stall[None] = 0
        for q in range(self.parts * PART_STRIDE):
            if q % PART_STRIDE == 0:
                p = q // PART_STRIDE
                lo = self.nl.bounds[p]
                hi = self.nl.bounds[p + 1]
                k = 0
                while k < n_steps:
                    t = t0 + k * dt
                    for term in ti.static(self.grain_terms):
                        if ti.static(hasattr(term, "begin_partition")):
                            term.begin_partition(p)
                    for i in range(lo, hi):
                        self._clear_grain(i)
                    for i in range(lo, hi):
                        for term in ti.static(self.grain_terms):
                            term.add_grain(i, t, dt)
                    if ti.static(self.ng > 0):
                        if p == 0:
                            self._set_poses(t + dt, dt)
                    self._barrier()
                    if self._stall[None]:
                        break
                    for i in range(lo, hi):
                        for term in ti.static(self.grain_terms):
                            term.finish_grain(i)
                        self.integrator.update_grain(i, dt)
                    if ti.static(self.ng > 0):
                        for g in range(p * self.ng // self.parts, (p + 1) * self.ng // self.parts):
                            self._place_geometry(g, dt)
                    self._barrier()
                    k += 1
                    if ti.static(self.nl.repair_on):
                        # a grain past skin / 2: its list repaired by task 0 while the others
                        # wait (every task reads `pending` before the first barrier, task 0
                        # clears it after), so the launch goes on
                        if self.nl.pending[None] and not self.nl.rebuild[None] and not self._stall[None]:
                            self._barrier()
                            if p == 0:
                                self.nl.repair()
                            self._barrier()
                    if self.nl.rebuild[None] or self.nl.pending[None] or self._stall[None]:
                        break
                if p == 0:
                    self._done[None] = k

    @ti.kernel
    def _step_fused(self, t0: ti.f64, dt: ti.f64, n_steps: ti.i32):
        ti.loop_config(serialize=True)
        for k in range(n_steps):
            self._step_body(t0 + k * dt, dt)

    @ti.kernel
    def _forces_kernel(self, t: ti.f64, dt: ti.f64):
        if ti.static(self.ng > 0):
            self._move_geometry(t, dt)
        self.nl.repair()
        self.nl.build(True)
        self._forces(t, dt)

    @ti.kernel
    def _diagnose(self, t: ti.f64, dt: ti.f64):
        s = self.s
        self.nan_idx[None] = -1
        self.ke[None] = 0.0
        self.vmax2[None] = 0.0
        self.max_ov[None] = 0.0
        self.max_ov_idx[None] = -1
        self.vmax_idx[None] = -1
        self.n_tan[None] = 0
        self.n_visc[None] = 0
        for i in range(self.n):
            xi, vi = s.x[i], s.v[i]
            bad = 0
            for k in ti.static(range(self.dim)):
                if ti.math.isnan(xi[k]) or ti.math.isinf(xi[k]) or ti.math.isnan(vi[k]) or ti.math.isinf(vi[k]):
                    bad = 1
            if bad:
                ti.atomic_max(self.nan_idx[None], i)
            e = 0.5 * vi.norm_sqr() / s.inv_mass[i]
            if ti.static(self.rotation):
                e += 0.5 * s.w[i].norm_sqr() / s.inv_inertia[i]
            self.ke[None] += ti.cast(e, ti.f64)
            old_v = ti.atomic_max(self.vmax2[None], ti.cast(vi.norm_sqr(), ti.f64))
            if vi.norm_sqr() > old_v:
                self.vmax_idx[None] = i
            ov = s.ov_track[i]  # the deepest overlap since the last check
            nt = 0
            nv = 0
            for term in ti.static(self.terms):
                if ti.static(term.has_stats):
                    o, a, b = term.stats(i, t, dt)
                    ov = ti.max(ov, o)
                    nt += a
                    nv += b
            s.ov_track[i] = 0.0
            old = ti.atomic_max(self.max_ov[None], ti.cast(ov, ti.f64))
            if ov > old:
                self.max_ov_idx[None] = i
            self.n_tan[None] += ti.cast(nt, ti.i64)
            self.n_visc[None] += ti.cast(nv, ti.i64)

    # -- host API -------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.t0 + self.step_count * self.dt

    def refresh(self):
        """Bring geometry, grid and neighbour list to the current time, every list rebuilt (for
        modules, and the guards of a frozen or replayed bed); on a frozen bed only when
        something moved since the last refresh."""
        key = self.integrator.contacts_key()
        if key is not None and key == getattr(self, "_refreshed_key", None):
            return
        self.nl.invalidate()
        self._upkeep(self.dem_dt if self.frozen else self.dt)
        self._refreshed_key = key

    def _upkeep(self, dt: float):
        """Geometry to the present time, then the list repair or build if flagged."""
        self._rebuild_kernel(self.t, dt, int(self.integrator.moves_geometry))

    def _maintain_lists(self):
        """For the guards: the list upkeep the next step would do anyway, done now (geometry to
        t, a repair or a build only if a particle past skin / 2 or an invalidation asked for
        one), so that a check leaves the run's state as it was, then the grid's flags (a
        particle outside the grid box, a cell over capacity) raised for the positions as they
        are (`CellGrid.recount`: repaired grains sit in their cells of the last build). Frozen
        and replayed beds (whose positions are set from outside) refresh as before."""
        if self.frozen:
            self.refresh()
            return
        self._upkeep(self.dt)
        self._recount_kernel()

    @ti.kernel
    def _recount_kernel(self):
        self.grid.recount(self.s.x, self.s.nt)

    @property
    def contacts_key(self):
        return self.integrator.contacts_key()

    def _set_step_coefficients(self):
        """Host-side per-dt coefficients: the viscous friction coefficient of a pair and a wall
        contact of a grain of the (uniform) mass (material.viscous_factor, docs/model.md 1.4)."""
        if self._gamma_dt == self.dt:
            return
        from .material import BED_FACTOR, viscous_factor
        mat = self.material
        m = float(self.model.mass[0]) if self.n else mat.mass
        g = [mat.gamma_pp, mat.gamma_pw]
        if mat.exponential_friction:
            bed = BED_FACTOR[bool(mat.rotation)]
            for k, (gamma, bodies) in enumerate(((mat.gamma_pp, 2), (mat.gamma_pw, 1))):
                x = bed * gamma * bodies * mat.spin_factor / m * self.dt
                g[k] = gamma * viscous_factor(x)
        self.gamma_eff.from_numpy(np.asarray(g, dtype=np.float64 if self.real == ti.f64 else np.float32))
        self._gamma_dt = self.dt

    def _steps(self, n: int):
        self._set_step_coefficients()
        if self.reorder_every and self.step_count >= self._next_reorder:
            self._reorder_if_scattered()
            self._next_reorder = self.step_count + self.reorder_every
        self.integrator.steps(n)

    def _grain_pairs(self):
        """Grain-grain pairs (i, j) of the Verlet list as it stands (slots)."""
        n, cap = self.n, self.nl.cap
        cnt = self.nl.n_nbr.to_numpy()[:n]
        nbr = self.nl.nbr.to_numpy()[:n * cap].reshape(n, cap)
        keep = np.arange(cap)[None, :] < cnt[:, None]
        i = np.repeat(np.arange(n), cnt)
        j = nbr[keep]
        grains = j < n
        return i[grains], j[grains]

    def _reorder_if_scattered(self) -> bool:
        """The periodic check: reorder if the cell order brings neighbours REORDER_GAIN times
        closer in memory than they are (reorder.spread); nothing before the list exists."""
        from .reorder import cell_order, spread
        if self.n < 2 or self.nl.builds[None] == 0:
            return False
        i, j = self._grain_pairs()
        perm = cell_order(self.s.x.to_numpy()[:self.n], self.grid)
        slot_of = np.empty(self.n, np.int64)
        slot_of[perm] = np.arange(self.n)
        now, best = spread(i, j), spread(i, j, slot_of)
        if not now > REORDER_GAIN * best:
            return False
        return self.reorder(perm)

    def reorder(self, perm=None) -> bool:
        """Sort the grains in memory by grid cell now (reorder.py; or by `perm`, a permutation
        of the slots); returns whether any moved."""
        from .reorder import cell_order, permute
        n = self.n
        if n < 2:
            return False
        if perm is None:
            perm = cell_order(self.s.x.to_numpy()[:n], self.grid)
        if np.array_equal(perm, np.arange(n)):
            return False
        permute(n, perm, self.s.grain_fields())
        self.order = perm if self.order is None else self.order[perm]
        self.positions_version += 1
        self.reorders += 1
        self.nl.invalidate()
        return True

    # -- grain ids <-> memory slots ------------------------------------------------------------
    def to_ids(self, a: np.ndarray) -> np.ndarray:
        """An array over the grains in memory order (N, ...) in the Model's order (grain ids)."""
        if self.order is None:
            return a
        out = np.empty_like(a)
        out[self.order] = a
        return out

    def to_slots(self, a: np.ndarray) -> np.ndarray:
        """An array over the grains in the Model's order (N, ...) in memory order."""
        a = np.asarray(a)
        return a if self.order is None else a[self.order]

    def grain_array(self, fld) -> np.ndarray:
        """Numpy copy of a per-grain field's grain entries (N, ...) in the Model's order."""
        return self.to_ids(fld.to_numpy()[:self.n])

    def grain_id(self, i: int) -> int:
        """The grain id (Model index) of memory slot i; geometry particles (i >= N) keep theirs."""
        i = int(i)
        return int(self.order[i]) if (self.order is not None and 0 <= i < self.n) else i

    def advance(self, n_steps: int, check: bool = True, stop=None) -> int:
        """Integrate n_steps steps, running module updates and guards on their triggers, then
        the guards. `stop()` (optional), asked between step chunks (at most check_every steps
        apart), ends the advance early, without the final guards. Returns the steps done."""
        if check:
            done = self.schedule.advance(self, n_steps, self._steps, stop)
            if done == n_steps:
                self.check()
        else:
            saved = self.schedule.entries
            self.schedule.entries = [e for e in saved if e[0] is not self._guard_trigger]
            try:
                done = self.schedule.advance(self, n_steps, self._steps, stop)
            finally:
                self.schedule.entries = saved
        return done

    def run(self, duration_s: float, check: bool = True):
        self.advance(int(round(duration_s / self.dt)), check=check)

    def check(self) -> dict:
        """Run the guards; raise SimulationError on any violation. Returns the diagnostics."""
        self._maintain_lists()
        step, t = self.step_count, self.t
        out = self.grid.outside[None]
        if out >= 0:
            xo = self.x[out]
            raise SimulationError(f"a particle left the domain box {self.model.lo}..{self.model.hi} m "
                                  f"(position {[round(float(c), 5) for c in xo]})", step, t, self.grain_id(out))
        cell = self.grid.overflow_cell[None]
        if cell >= 0:
            held = max(int(self.grid.count[cell]), int(self.grid.fill[cell]))
            inside = np.nonzero(self._cells_now() == cell)[0]
            raise SimulationError(
                f"grid cell {cell} holds {held} particles, above its capacity "
                f"{self.grid.capacity} (grid_cell_capacity): particles are crushed together",
                step, t, self.grain_id(inside[0]) if inside.size else None)
        nover = self.nl.overflow[None]
        if nover >= 0:
            raise SimulationError(
                f"a grain has more neighbours within the skin than neighbour_capacity = "
                f"{self.nl.cap} (pairs) / {self.nl.gcap} (geometry) allow: particles are crushed "
                "together, or pass a larger neighbour_capacity / geometry_capacity", step, t, self.grain_id(nover))
        if self.frozen:
            self.last_diag = dict(step=step, kinetic_energy_J=0.0, max_overlap_rel=0.0,
                                  max_speed_m_s=0.0, tangential_contacts=0, viscous_contacts=0)
            return self.last_diag
        self._set_step_coefficients()
        self._diagnose(t, self.dt)
        nan = self.nan_idx[None]
        if nan >= 0:
            raise SimulationError("position or velocity became NaN/inf; reduce dt", step, t, self.grain_id(nan))
        ov = self.max_ov[None]
        if ov > self.overlap_limit:
            raise SimulationError(f"overlap {ov:.3f} of the contact distance exceeds overlap_limit "
                                  f"{self.overlap_limit} (stiffness too low or impact too fast)",
                                  step, t, self.grain_id(self.max_ov_idx[None]))
        ke = self.ke[None]
        if ke > self.energy_limit_J:
            raise SimulationError(f"kinetic energy {ke:.4g} J exceeds the runaway limit "
                                  f"{self.energy_limit_J:.4g} J: the integration is unstable "
                                  "(the particle named is the fastest)",
                                  step, t, self.grain_id(self.vmax_idx[None]))
        self.last_diag = dict(step=step, kinetic_energy_J=ke, max_overlap_rel=ov,
                              max_speed_m_s=math.sqrt(self.vmax2[None]),
                              tangential_contacts=int(self.n_tan[None]),
                              viscous_contacts=int(self.n_visc[None]),
                              neighbour_builds=int(self.nl.builds[None]),
                              neighbour_repairs=int(self.nl.repairs[None]))
        return self.last_diag

    def _cells_now(self) -> np.ndarray:
        """Flat grid cell of every particle (slots) at its present position (host; for errors)."""
        g = self.grid
        x = self.s.x.to_numpy()[:self.nt]
        k = np.floor((x - np.asarray(g.lo)) / g.cell_size).astype(np.int64)
        k = np.clip(k, 1, np.asarray(g.shape) - 2)
        return np.ravel_multi_index(tuple(k.T), g.shape)

    def diagnostics(self) -> dict:
        """Diagnostics of the current state (the last check's if it is current)."""
        if self.last_diag is not None and self.last_diag["step"] == self.step_count:
            return self.last_diag
        return self.check()

    def warmup(self) -> float:
        """Compile the step kernel (JIT); returns seconds spent. The serial and partitioned
        kernels take no step; the parallel kernel compiles on its first step, so it advances one
        (step_count counts it)."""
        self._set_step_coefficients()
        return self.integrator.warmup()

    def compute_forces(self, rebuild: bool = True) -> dict:
        """Forces f (N, dim) in N and torques tq (N, spin) in N m on the grains at the current
        positions, velocities and spins, without advancing (gravity included). rebuild=False
        uses the neighbour list as it is (rebuilt only if a particle moved past skin / 2)."""
        if rebuild:
            self.nl.invalidate()
        self._set_step_coefficients()
        self._forces_kernel(self.t, self.dt)
        out = dict(f=self.grain_array(self.s.f))
        if self.rotation:
            out["tq"] = self.grain_array(self.s.tq)
        return out

    def state(self) -> dict:
        """Numpy copies: x (N, dim) m, v (N, dim) m/s, tag (N,), w spins, geometry positions."""
        n, s = self.n, self.s
        g = self.grain_array
        out = dict(x=g(s.x), v=g(s.v), radius=g(s.radius), tag=g(s.tag))
        if self.rotation:
            w = g(s.w)
            out["w"] = w[:, 0] if self.dim == 2 else w
        if self.ng:
            xa = s.x.to_numpy()
            out["geom_x"] = xa[n:n + self.ng]
            out["geom_radius"] = s.radius.to_numpy()[n:n + self.ng]
        return out

    def set_tags(self, tags: np.ndarray):
        t = self.s.tag.to_numpy()
        t[:self.n] = self.to_slots(tags)
        self.s.tag.from_numpy(t)

    def set_velocities(self, v: np.ndarray, w=None):
        s = self.s
        va = s.v.to_numpy()
        va[:self.n] = self.to_slots(v)
        s.v.from_numpy(va)
        if s.predicted:
            s.v_est.from_numpy(va[:max(self.n, 1)])
        if self.rotation and w is not None:
            wa = s.w.to_numpy()
            wa[:self.n] = self.to_slots(np.asarray(w).reshape(self.n, self.spin_n))
            s.w.from_numpy(wa)
            if s.predict_tangential:
                s.w_est.from_numpy(wa)

    def set_positions(self, x, geom_x=None):
        """Replace grain positions (N, dim) m (and geometry positions (G, dim) if given)."""
        xa = self.s.x.to_numpy()
        xa[:self.n] = self.to_slots(np.asarray(x, float).reshape(self.n, self.dim))
        if geom_x is not None and self.ng:
            xa[self.n:self.n + self.ng] = geom_x
        self.s.x.from_numpy(xa)
        self.positions_version += 1
        self.nl.invalidate()

    def set_radius(self, radius, mass=None):
        """Change grain radii (m) at run time (shrinking grains), and masses (kg) if given;
        refused if a diameter plus the skin no longer fits the grid cell."""
        r = np.asarray(radius, float).reshape(self.n)
        if not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise SSFInputError("radius must be finite and > 0 m for every grain")
        rg = self.model.geom_radius
        rmax = max(r.max(initial=0.0), rg.max(initial=0.0))
        if 2 * rmax + self.skin > self.grid.cell_size * (1 + 1e-12):
            raise SSFInputError(f"radius: largest diameter {2 * rmax:.4g} m plus skin {self.skin:.3g} m "
                                f"exceeds the grid cell {self.grid.cell_size:.4g} m; allowed: "
                                f"radius <= {(self.grid.cell_size - self.skin) / 2:.4g} m")
        ra = self.s.radius.to_numpy()
        m = self.model.mass if mass is None else np.asarray(mass, float).reshape(self.n)
        if np.any(~(m > 0)):
            raise SSFInputError("mass must be > 0 kg for every grain")
        r, m = self.to_slots(r), self.to_slots(m)
        ra[:self.n] = r
        self.s.radius.from_numpy(ra)
        self.s.set_mass(m, r)
        self.nl.invalidate()

    def contact_set(self, gap: float = 0.0):
        """The shared ContactSet of this simulation for a surface gap (m): modules asking for the
        same gap get the same set, built once per step (contact_set.py)."""
        from .contact_set import ContactSet
        sets = self.__dict__.setdefault("_contact_sets", {})
        key = float(gap)
        if key not in sets:
            sets[key] = ContactSet(self, gap=key)
        return sets[key]

    def export_state(self) -> tuple[dict, dict]:
        """The complete state for a checkpoint (checkpoint.snapshot): every field of the run as
        numpy arrays, and the plain host attributes (step count, triggers, module counters)."""
        from .checkpoint import snapshot
        return snapshot(self)

    def import_state(self, fields: dict, host: dict) -> None:
        """Restore what `export_state` returned into a Simulation of the same model."""
        from .checkpoint import restore
        restore(self, fields, host)

    def nbytes(self) -> int:
        """Bytes of device memory: state (module fields included), grid, lists, force terms,
        shared contact sets, plus what modules hold besides (stored trajectory frames)."""
        return (self.s.nbytes() + self.grid.nbytes + self.nl.nbytes
                + sum(t.nbytes() for t in self.terms) + sum(m.extra_nbytes() for m in self.model.modules)
                + sum(c.nbytes() for c in self.__dict__.get("_contact_sets", {}).values()))
