"""Exceptions raised for bad input and for runs that become unphysical.

Contract: every error names the parameter (or quantity) at fault and, where it applies, the
allowed range, so the CLI can print it verbatim and exit with status 2 (input) or 3 (run).
"""


class SSFInputError(ValueError):
    """Bad user input: unknown key, value out of range, unsafe time step, bad particle file."""


class SimulationError(RuntimeError):
    """A run that became unphysical (NaN, runaway energy, excess overlap, grid overflow,
    particle left the domain). Raised after the outputs written so far were flushed."""

    def __init__(self, message: str, step: int | None = None, time_s: float | None = None,
                 particle: int | None = None):
        where = []
        if step is not None:
            where.append(f"step {step}")
        if time_s is not None:
            where.append(f"t = {time_s:.6g} s")
        if particle is not None:
            where.append(f"particle {particle}")
        super().__init__(message + (f" (at {', '.join(where)})" if where else ""))
        self.step, self.time_s, self.particle = step, time_s, particle
