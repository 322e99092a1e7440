"""Triggers and the schedule that runs operations between integrator steps.

Contract: a trigger answers `steps_until(sim)`: how many steps from now until it fires (>= 1;
None: never again), and `fired(sim)` is called after it fired. Triggers:
  EverySteps(n)        fires when sim.step_count is a multiple of n,
  EverySeconds(dt_s)   fires when simulated time reaches the next multiple of dt_s (from t_first_s;
                       a step ending within half a step of it counts),
  AtTimes(times_s)     fires once at each listed time (events: create bonds, change aeration).
`Schedule.add(trigger, action, name)` registers `action(sim)`; `Schedule.advance(sim, n)` moves
the integrator n steps in chunks that end exactly at the next firing step and runs every due
action in the order added (`stop`: a callable asked after each chunk that can end it early).
The Simulation keeps one schedule for module updates and guard checks; the run driver adds its
writers (metrics, frames) to it.
"""
from __future__ import annotations

import math


class EverySteps:
    def __init__(self, n: int):
        if int(n) < 1:
            raise ValueError(f"EverySteps needs n >= 1; got {n}")
        self.n = int(n)

    def steps_until(self, sim):
        return self.n - sim.step_count % self.n

    def due(self, sim) -> bool:
        return sim.step_count % self.n == 0

    def fired(self, sim):
        pass


class EverySeconds:
    def __init__(self, dt_s: float, t_first_s: float | None = None):
        if not dt_s > 0:
            raise ValueError(f"EverySeconds needs dt_s > 0; got {dt_s}")
        self.dt_s = float(dt_s)
        self.next_t = self.dt_s if t_first_s is None else float(t_first_s)

    def steps_until(self, sim):
        return max(1, int(math.ceil((self.next_t - sim.t) / sim.dt - 1e-9)))

    def due(self, sim) -> bool:
        return sim.t >= self.next_t - 0.5 * sim.dt

    def fired(self, sim):
        while self.next_t <= sim.t + 0.5 * sim.dt:
            self.next_t += self.dt_s


class AtTimes:
    def __init__(self, times_s):
        self.times = sorted(float(t) for t in times_s)

    def steps_until(self, sim):
        ahead = [t for t in self.times if t > sim.t + 0.5 * sim.dt]
        if not ahead:
            return None
        return max(1, int(math.ceil((ahead[0] - sim.t) / sim.dt - 1e-9)))

    def due(self, sim) -> bool:
        return bool(self.times) and sim.t >= self.times[0] - 0.5 * sim.dt

    def fired(self, sim):
        self.times = [t for t in self.times if t > sim.t + 0.5 * sim.dt]


class Schedule:
    def __init__(self):
        self.entries = []

    def add(self, trigger, action, name: str = ""):
        self.entries.append((trigger, action, name))
        return trigger

    def remove(self, trigger):
        self.entries = [e for e in self.entries if e[0] is not trigger]

    def advance(self, sim, n_steps: int, step_fn, stop=None) -> int:
        """Advance `n_steps` with `step_fn(k)` in chunks, firing due actions after each chunk;
        `stop()` (optional), asked after each chunk, ends the advance early when true. Returns
        the steps done."""
        done = 0
        n_steps = int(n_steps)
        while done < n_steps:
            chunk = n_steps - done
            for trig, _a, _n in self.entries:
                k = trig.steps_until(sim)
                if k is not None:
                    chunk = min(chunk, k)
            step_fn(chunk)
            done += chunk
            self.fire_due(sim)
            if stop is not None and done < n_steps and stop():
                break
        return done

    def fire_due(self, sim):
        for trig, action, _n in list(self.entries):
            if trig.due(sim):
                action(sim)
                trig.fired(sim)
