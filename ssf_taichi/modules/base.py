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

    def force_terms(self) -> list:
        """Force terms (forces.ForceTerm) this module adds to the DEM step (none by default)."""
        return []
