"""Time integrators behind one interface (docs/model.md section 1.5).

Contract: an integrator is bound to a Simulation (`bind(sim)`) and provides
  - `name`, `moves_grains` (bool: False means the DEM guards have nothing to check),
    `moves_geometry` (geometry particles follow their motion at the current time),
  - `steps(n)`: advance the state by n steps of `sim.dt` (and `sim.step_count` by n),
  - `warmup()`: compile what `steps` runs, without advancing; returns seconds,
  - `contacts_key()`: a value that changes whenever the contact set may have changed (modules
    cache their contact sets on it), or None when it changes every step,
  - `update(dt)` (`@ti.func`, only for integrators that run inside the DEM step kernel).
`LeapFrog` is the DEM (kick-drift: v(t+dt/2) = v(t-dt/2) + F/m dt, x(t+dt) = x(t) + v(t+dt/2) dt,
spins likewise with the torque; the predicted estimate v(t) = v(t+dt/2) - ... is kept for the
dashpot). `FrozenBed` keeps the grains where they are and only advances time (geometry follows
its motion): heat or water on a static bed. `Replay` loads the positions of a stored
`Trajectory` frame by frame (post-processing, as in the thesis ch. 5).
"""

import time

import taichi as ti

from .errors import SimulationError, SSFInputError


@ti.data_oriented
class LeapFrog:
    name = "leapfrog"
    moves_grains = True
    moves_geometry = True

    def bind(self, sim):
        self.sim = sim
        self.s = sim.s

    @ti.func
    def update_grain(self, i, dt):
        """One grain's kick-drift (the parallel kernel fuses it into its last loop)."""
        s = self.s
        a = s.f[i] * s.inv_mass[i]
        vn = s.v[i] + a * dt
        s.v[i] = vn
        xn = s.x[i] + vn * dt
        s.x[i] = xn
        self.sim.nl.flag_moved(i, xn)
        if ti.static(s.predicted):
            s.v_est[i] = vn + 0.5 * dt * a
        if ti.static(s.rotation):
            al = s.tq[i] * s.inv_inertia[i]
            wn = s.w[i] + al * dt
            s.w[i] = wn
            if ti.static(s.predict_tangential):
                s.w_est[i] = wn + 0.5 * dt * al

    @ti.func
    def update(self, dt):
        for i in range(self.s.n):
            self.update_grain(i, dt)

    def steps(self, n: int):
        sim = self.sim
        if n <= 0:
            return
        if sim.serial:
            sim._step_fused(sim.t, sim.dt, n)
            sim.step_count += n
        elif sim.parts:
            if sim.ng:
                sim._geometry_kernel(sim.t, sim.dt)
            while n > 0:
                if sim.nl.rebuild[None] or sim.nl.pending[None]:
                    sim._rebuild_kernel(sim.t, sim.dt, 0)
                sim._steps_partitioned(sim.t, sim.dt, n)
                done = int(sim._done[None])
                sim.step_count += done
                n -= done
                if sim._stall[None]:
                    raise SimulationError(
                        f"step {sim.step_count}, t = {sim.t:.6g} s: the partitioned kernel's "
                        f"{sim.parts} partitions did not run side by side (a barrier timed out); "
                        "use kernel 'serial' or 'parallel', or fewer CPU threads")
        else:
            if sim.ng:   # each step leaves the geometry at the next step's time; bring it to t
                sim._geometry_kernel(sim.t, sim.dt)
            for _ in range(n):
                if sim.nl.rebuild[None]:
                    sim._rebuild_kernel(sim.t, sim.dt, 0)
                sim._step_parallel(sim.t, sim.dt)
                sim.step_count += 1

    def warmup(self) -> float:
        t0 = time.perf_counter()
        sim = self.sim
        if sim.serial:
            sim._step_fused(sim.t, sim.dt, 0)
        elif sim.parts:
            sim._steps_partitioned(sim.t, sim.dt, 0)   # compiles; takes no step
        else:
            self.steps(1)  # a parallel step kernel compiles on its first step
        ti.sync()
        return time.perf_counter() - t0

    def contacts_key(self):
        return None


class FrozenBed:
    """Grains never move; time advances in steps of `time_step_s` (no DEM kernel runs)."""
    name = "frozen"
    moves_grains = False
    moves_geometry = True

    def __init__(self, time_step_s: float = 1e-3):
        if not time_step_s > 0:
            raise SSFInputError(f"time_step_s must be > 0 s; got {time_step_s}")
        self.time_step_s = float(time_step_s)

    def bind(self, sim):
        self.sim = sim
        sim.dem_dt = sim.dt
        sim.dt = self.time_step_s  # time resolution only: no DEM step is ever taken

    def steps(self, n: int):
        if n > 0:
            self.sim.step_count += n

    def warmup(self) -> float:
        return 0.0

    def contacts_key(self):
        sim = self.sim
        return (sim.positions_version, sim.t if sim.ng else None)


class Replay(FrozenBed):
    """Positions follow the frames of a stored Trajectory: at every step chunk the frame nearest
    in time is loaded (zero-order hold); with `loop`, past its end the part from `loop_start_s`
    (default: the start) repeats."""
    name = "replay"

    def __init__(self, trajectory, loop: bool = False, loop_start_s: float | None = None,
                 time_step_s: float = 1e-3):
        super().__init__(time_step_s)
        self.traj, self.loop, self.loop_start_s = trajectory, bool(loop), loop_start_s
        if loop_start_s is not None and not trajectory.times_s[0] <= loop_start_s < trajectory.times_s[-1]:
            raise SSFInputError(f"loop_start = {loop_start_s} s must lie inside the trajectory "
                                f"({trajectory.times_s[0]}..{trajectory.times_s[-1]} s)")
        self._frame = None

    def bind(self, sim):
        if self.traj.x.shape[1:] != sim.model.x.shape:
            raise SSFInputError(f"trajectory holds {self.traj.x.shape[1:]} positions; the model "
                                f"has {sim.model.x.shape}: record it from the same scene and parameters")
        super().bind(sim)
        self.moves_geometry = self.traj.geom_x is None
        self._load(0.0)

    def contacts_key(self):
        sim = self.sim
        moving_geom = self.traj.geom_x is None and sim.ng > 0
        return (sim.positions_version, sim.t if moving_geom else None)

    def _load(self, t):
        k = self.traj.frame_index(t, self.loop, self.loop_start_s)
        if k != self._frame:
            g = self.traj.geom_x[k] if self.traj.geom_x is not None else None
            self.sim.set_positions(self.traj.x[k], g)
            self._frame = k

    def steps(self, n: int):
        super().steps(n)
        self._load(self.sim.t)
