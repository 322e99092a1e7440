"""Contract for physics modules that attach to a Simulation.

A module is created by the scene (with its own frozen parameter dataclass) and added with
`ModelBuilder.add_module`. The Simulation then calls, in order:
  `build(sim)`            allocate the module's fields (only now: nothing exists before),
  `initialize(sim)`       write initial values,
  `update(sim, t, dt_m)`  every `interval_s` seconds of simulated time (its own step, e.g. the
                          heat step), using the contact set of the current DEM state,
and the run driver reads `metrics(sim)` (flat dict of floats for metrics.csv), `summary(sim)`
(nested dict for summary.json), `particle_values(sim)` (per-grain arrays for colouring and
trajectories) and `extra_plots(run)`.
Modules never change positions or velocities unless they say so (`moves_particles`).
"""
from __future__ import annotations


class PhysicsModule:
    name = "base"
    moves_particles = False
    #: False: the Simulation never calls `update` (a module whose work is all in its force
    #: terms); every update refreshes the neighbour list, so idle updates cost a rebuild each
    updates = True
    #: True: the module reads and writes grains only through the Simulation's host API
    #: (`state()`, `grain_array()`, `to_ids()` / `to_slots()`) and its per-grain fields are
    #: State fields of the default size, so the engine may reorder the grains in memory
    #: (reorder.py); False (the default) keeps the grains in the Model's order
    reorderable = False

    def build(self, sim) -> None:
        raise NotImplementedError

    def initialize(self, sim) -> None:
        pass

    @property
    def interval_s(self) -> float | None:
        """Simulated time between updates (s), or None to update every DEM step chunk."""
        return None

    def dt_limit(self, material) -> float | None:
        """Extra limit on the DEM step (s) this module's stiffness imposes, or None."""
        return None

    def update(self, sim, t: float, dt_module: float) -> None:
        pass

    def metrics(self, sim) -> dict:
        return {}

    def summary(self, sim) -> dict:
        return {}

    def particle_values(self, sim) -> dict:
        return {}

    def nbytes(self) -> int:
        """Memory this module uses (its per-grain fields and its contact set), bytes."""
        return 0

    def extra_nbytes(self) -> int:
        """Memory outside the Simulation's State and shared contact sets (e.g. stored frames)."""
        return 0

    def force_terms(self, model) -> list:
        """Force terms (forces.ForceTerm) this module adds to the DEM step of a Simulation of
        `model` (none by default); called once per Simulation, before `build`."""
        return []


class SteppedModule(PhysicsModule):
    """A module that integrates on its own fixed step `step_s` (s) over the current contact set:
    `update` runs every own step due by the time it is called (the schedule calls it every
    `interval_s`, up to half a DEM step early), and a subclass implements `own_step(sim, t0, dt)`
    (one step from t0) and sets `t_int` (time integrated up to) in `initialize`."""
    t_int = 0.0
    steps = 0

    @property
    def step_s(self) -> float:
        raise NotImplementedError

    @property
    def interval_s(self) -> float:
        return self.step_s

    def own_step(self, sim, t0: float, dt: float) -> None:
        raise NotImplementedError

    def update(self, sim, t: float, dt_module: float) -> None:
        import math
        dt = self.step_s
        n = int(math.floor((t - self.t_int + 0.5 * sim.dt) / dt + 1e-9))
        if n <= 0 or sim.n == 0:
            return
        self.cs.build()  # the shared contact set: built once per step and positions
        for _ in range(n):
            t0 = self.t_int
            self.own_step(sim, t0, dt)
            self.t_int = t0 + dt
            self.steps += 1
