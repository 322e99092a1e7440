"""Exceptions raised for bad input, for runs that become unphysical and for stop signals.

Contract: every error names the parameter (or quantity) at fault and, where it applies, the
allowed range, so the CLI can print it verbatim and exit with status 2 (input) or 3 (run).
`RunInterrupted` is raised by the run driver's SIGINT/SIGTERM handler; it is a
KeyboardInterrupt (code that stops on Ctrl-C stops on it too) carrying the signal number and
the exit status 128 + signal (130 for SIGINT, 143 for SIGTERM). `WallTimeLimit` is the same stop
asked for by the run itself (`max_wall_s`, the CLI's --max-hours, as GROMACS' -maxh): exit
status 75 (EX_TEMPFAIL, "try again": a job script resubmits with --resume).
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


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM); `exit_status` = 128 + signal number."""

    def __init__(self, signum: int):
        import signal
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f"signal {signum}"
        super().__init__(f"interrupted by {name}")
        self.signum = int(signum)
        self.signal_name = name
        self.exit_status = 128 + int(signum)

    def __reduce__(self):   # picklable (a run on a dask worker or a process pool)
        return (type(self), (self.signum,))


#: exit status of a run stopped at its wall-time limit (sysexits.h EX_TEMPFAIL)
WALL_TIME_EXIT_STATUS = 75


class WallTimeLimit(RunInterrupted):
    """A run that reached its wall-time limit (`max_wall_s`): stopped like a signal, between
    launches, with a checkpoint to go on from; `exit_status` = WALL_TIME_EXIT_STATUS."""

    def __init__(self, limit_s: float, out_dir=None):
        KeyboardInterrupt.__init__(self, f"stopped at the wall-time limit ({limit_s / 3600:.4g} h)"
                                   + (f"; continue with --resume {out_dir}" if out_dir else ""))
        self.signum = None
        self.signal_name = "wall-time limit"
        self.exit_status = WALL_TIME_EXIT_STATUS
        self.limit_s = float(limit_s)
        self.out_dir = out_dir

    def __reduce__(self):
        return (type(self), (self.limit_s, self.out_dir))
