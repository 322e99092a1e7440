"""Frozen beds and stored trajectories: scalar-field modules without (re)running the DEM.

The thesis ran water transfer on particle positions stored at 1 s intervals ("post-processing",
ch. 5) to study parameters fast, and fitted alpha on a static bed. Contract:
  `FrozenSimulation(model, time_step_s=1e-3)`: a Simulation whose grains never move. Time
      advances in steps of `time_step_s` (no DEM kernel runs), geometry follows its motion,
      modules update on their schedule on the frozen contact set; `check()` only refreshes the
      grid, and only when something moved. `contacts_key` changes whenever positions change, so
      modules may cache their contact sets on it.
  `Trajectory(times_s (F,), x (F, N, dim), geom_x (F, G, dim) or None, radius (N,))`, with
      `save(path)` / `Trajectory.load(path)`: HDF5 (.h5, io/trajectory_h5.py) or npz (older
      runs; still loaded). A loaded HDF5 trajectory is lazy: x, v, geom_x are h5py datasets read
      on indexing (`x[k]` one frame; ReplaySimulation reads only the frames it loads);
      `blocks(max_bytes)` yields (start, stop, t, x, v) numpy blocks of frames for analyses
      that go through every frame (analysis/pept.py); `close()` closes the file.
  `TrajectoryRecorder(interval_s)`: a PhysicsModule named 'trajectory' that stores the grain (and
      geometry) positions at t = 0 and every interval_s. In a run (the driver calls
      `bind_output(run folder)`) the frames go to disk as they are taken, into
      `trajectory.h5` (chunked, compressed), so memory does not grow with the run; outside a run
      they stay in memory (as does a recorder whose filename ends in .npz, written at the end).
      `trajectory()` returns them (lazily from the file when streamed); the run driver's
      `plots(writer)` hook closes the file (or writes the in-memory frames into the run folder).
  `ReplaySimulation(model, trajectory, loop=False)`: a FrozenSimulation whose positions follow the
      stored frames: at every module update the frame nearest in time is loaded (zero-order hold
      of the contact set between frames); with loop=True, past its end the part from
      `loop_start_s` (default: the start) repeats: record whole rotations after the spin-up, so
      that the last frame matches the loop start.
  `replay(model, trajectory, modules, duration_s, loop=False)` runs `modules` (fresh instances,
      other parameters) on a stored trajectory and returns the ReplaySimulation.
Error of post-processing: contacts shorter than the frame interval are missed or stretched;
benchmarks/postprocess_error.py measures it against the coupled run.
"""

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import taichi as ti

from .engine import Simulation
from .integrators import FrozenBed, Replay
from .errors import SSFInputError
from .modules.base import PhysicsModule


def frozen_bed(x, modules, walls=(), radius=None, pad: float = 0.02, time_step_s: float = 1e-3):
    """A FrozenSimulation of 2D wheat grains at positions x (N, 2) m with the given modules and
    walls, in a box `pad` m around them, overlaps unchecked (tests and verification cases)."""
    from .material import WHEAT
    from .model import ModelBuilder
    b = ModelBuilder(2, WHEAT)
    b.add_grains(np.asarray(x, float), radius=radius)
    for w in walls:
        b.add_wall(w)
    for m in modules:
        b.add_module(m)
    x = np.asarray(x, float)
    return FrozenSimulation(b.finalize(x.min(0) - pad, x.max(0) + pad, check_overlap=False),
                            time_step_s=time_step_s)


def FrozenSimulation(model, dt: float | None = None, unsafe: bool = False,
                     time_step_s: float = 1e-3, **kw) -> Simulation:
    """A Simulation whose grains never move (integrators.FrozenBed)."""
    kw.pop("kernel", None)
    return Simulation(model, integrator=FrozenBed(time_step_s), kernel="parallel", **kw)


@dataclass
class Trajectory:
    times_s: np.ndarray
    x: np.ndarray
    radius: np.ndarray
    geom_x: np.ndarray | None = None
    v: np.ndarray | None = None          # velocities (F, N, dim) m/s, when recorded
    tag: np.ndarray | None = None        # colour tags (N,)
    meta: dict | None = None             # JSON-able run facts (omega_rad_s, tracers, ...)
    file: object = dataclasses.field(default=None, repr=False, compare=False)   # open h5py.File

    @property
    def n_frames(self) -> int:
        return len(self.times_s)

    def frame_range(self, t_range=None) -> tuple[int, int]:
        """(first, stop) frame indices of the frames with t_range[0] <= t <= t_range[1] (s; a
        frame within 1e-9 s of an end counts), all frames without t_range."""
        if t_range is None:
            return 0, self.n_frames
        times = np.asarray(self.times_s, float)
        return (int(np.searchsorted(times, float(t_range[0]) - 1e-9, "left")),
                int(np.searchsorted(times, float(t_range[1]) + 1e-9, "right")))

    def blocks(self, max_bytes: int | None = None, velocities: bool = True, t_range=None):
        """(start, stop, t (B,), x (B, N, dim), v (B, N, dim) or None) numpy float64 blocks of
        consecutive frames, each under max_bytes (64 MiB by default); `t_range` (t0, t1) in s:
        only the frames in that window (`frame_range`)."""
        from .io.trajectory_h5 import MAX_BLOCK_BYTES, frame_blocks
        n, dim = self.x.shape[1], self.x.shape[2]
        per_frame = 8 * n * dim * (2 if (velocities and self.v is not None) else 1)
        first, stop = self.frame_range(t_range)
        for a, b in frame_blocks(max(stop - first, 0), per_frame, max_bytes or MAX_BLOCK_BYTES):
            a, b = a + first, b + first
            v = np.asarray(self.v[a:b], float) if (velocities and self.v is not None) else None
            yield a, b, np.asarray(self.times_s[a:b], float), np.asarray(self.x[a:b], float), v

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None

    @property
    def interval_s(self) -> float:
        return float(np.median(np.diff(self.times_s))) if len(self.times_s) > 1 else 0.0

    def save(self, path) -> Path:
        """HDF5 for a .h5 / .hdf5 name (frame by frame, never all in memory), else npz."""
        import json
        path = Path(path)
        if path.suffix.lower() in (".h5", ".hdf5"):
            from .io.trajectory_h5 import TrajectoryWriter
            w = TrajectoryWriter(path, self.radius, self.x.shape[2], dtype=self.x.dtype,
                                 velocities=self.v is not None,
                                 n_geometry=self.geom_x.shape[1] if self.geom_x is not None else 0,
                                 tag=self.tag, meta=self.meta)
            try:
                for k in range(self.n_frames):
                    w.append(self.times_s[k], self.x[k], None if self.v is None else self.v[k],
                             None if self.geom_x is None else self.geom_x[k])
            finally:
                w.close()
            return path
        extra = {k: getattr(self, k) for k in ("geom_x", "v", "tag") if getattr(self, k) is not None}
        if self.meta is not None:
            extra["meta_json"] = np.asarray(json.dumps(self.meta))
        np.savez_compressed(path, times_s=self.times_s, x=self.x, radius=self.radius, **extra)
        return path

    @classmethod
    def load(cls, path) -> "Trajectory":
        from .io.trajectory_h5 import is_hdf5, read_checked
        if is_hdf5(path):   # lazy: datasets stay in the file
            d = read_checked(path, "trajectory file")
            return cls(d["times_s"], d["x"], d["radius"], d["geom_x"], d["v"], d["tag"], d["meta"], d["file"])
        from .validate import read_trajectory_file
        d = read_trajectory_file(path, "trajectory file")   # checked: SSFInputError if malformed
        return cls(d["times_s"], d["x"], d["radius"], d["geom_x"], d["v"], d["tag"], d["meta"])

    def frame_index(self, t: float, loop: bool = False, loop_start_s: float | None = None) -> int:
        """Frame nearest to t; past the end with `loop`, the part from loop_start_s (default
        the first frame) to the end repeats."""
        end = float(self.times_s[-1])
        if loop and t > end + 0.5 * self.interval_s:   # the last frame is nearest up to there
            start = float(self.times_s[0]) if loop_start_s is None else float(loop_start_s)
            if end - start > 0:
                t = start + (t - start) % (end - start)
        k = int(np.searchsorted(self.times_s, t))
        if k >= len(self.times_s):
            return len(self.times_s) - 1
        if k > 0 and t - self.times_s[k - 1] <= self.times_s[k] - t:
            k -= 1
        return k


class TrajectoryRecorder(PhysicsModule):
    """Stores grain positions (and, with `velocities`, velocities; with `geometry`, geometry
    positions) at t = 0 and every `interval_s`, as `dtype` (float32 halves the memory of long
    mixer runs); `meta` is saved with them."""
    name = "trajectory"
    reorderable = True   # reads the grains through the Simulation's id mapping

    def __init__(self, interval_s: float = 1.0, filename: str = "trajectory.h5", velocities: bool = False,
                 geometry: bool = True, dtype=np.float64, meta: dict | None = None):
        if not interval_s > 0:
            raise SSFInputError(f"trajectory interval must be > 0 s; got {interval_s}")
        self._interval = float(interval_s)
        self.filename = filename
        self.velocities, self.geometry, self.dtype = bool(velocities), bool(geometry), dtype
        self.meta = dict(meta or {})
        self.times, self.frames, self.geom, self.vel = [], [], [], []
        self.count = 0          # frames taken
        self.path = None        # the HDF5 file frames are streamed to, once bound to a run folder
        self._store = None      # its open writer

    @property
    def interval_s(self) -> float:
        return self._interval

    def build(self, sim) -> None:
        pass  # host-side lists only

    def _record(self, sim, t):
        xa = sim.x.to_numpy()
        x = sim.to_ids(xa[:sim.n]).astype(self.dtype)
        v = sim.grain_array(sim.v).astype(self.dtype) if self.velocities else None
        g = xa[sim.n:sim.n + sim.ng].astype(self.dtype) if (sim.ng and self.geometry) else None
        self.count += 1
        self._shape = (int(x.shape[1]), 0 if g is None else int(len(g)))   # (dim, geometry particles)
        if self._store is not None:
            self._store.append(t, x, v, g)
            return
        self.times.append(float(t))
        self.frames.append(x)
        if v is not None:
            self.vel.append(v)
        if g is not None:
            self.geom.append(g)

    def bind_output(self, out_dir) -> None:
        """Stream the frames into out_dir/filename from now on (the frames so far go first);
        a filename not ending in .h5 / .hdf5 keeps them in memory."""
        if self._store is not None or not str(self.filename).lower().endswith((".h5", ".hdf5")):
            return
        from .io.trajectory_h5 import TrajectoryWriter
        self.path = Path(out_dir) / self.filename
        dim, n_geom = self._shape
        # a resumed run (count restored from a checkpoint) continues the file after its frames
        self._store = TrajectoryWriter(self.path, self.radius, dim, dtype=self.dtype, velocities=self.velocities,
                                       n_geometry=n_geom, tag=self.tag,
                                       meta=self.meta or None, keep_frames=self.count - len(self.times))
        for k, t in enumerate(self.times):
            self._store.append(t, self.frames[k], self.vel[k] if self.vel else None,
                               self.geom[k] if self.geom else None)
        self.times, self.frames, self.geom, self.vel = [], [], [], []

    def initialize(self, sim) -> None:
        self.radius = sim.grain_array(sim.radius).copy()
        self.tag = sim.grain_array(sim.tag).copy()
        self._record(sim, sim.t)
        self._next = sim.t + self._interval

    def update(self, sim, t, dt_module) -> None:
        # own schedule: the engine's first call may come before t = interval
        if t >= self._next - 0.5 * sim.dt:
            self._record(sim, t)
            self._next += self._interval

    def trajectory(self) -> Trajectory:
        if self.path is not None:   # streamed: read lazily from the file
            if self._store is not None:
                from .io.trajectory_h5 import open_arrays
                self._store.flush()
                d = open_arrays(self._store.file)
                return Trajectory(d["times_s"], d["x"], d["radius"], d["geom_x"], d["v"], d["tag"], d["meta"])
            return Trajectory.load(self.path)
        return Trajectory(np.asarray(self.times), np.asarray(self.frames), self.radius,
                          np.asarray(self.geom) if self.geom else None,
                          np.asarray(self.vel) if self.vel else None, self.tag, self.meta or None)

    def summary(self, sim) -> dict:
        return dict(frames=self.count, interval_s=self._interval, file=self.filename,
                    streamed=self.path is not None)

    def nbytes(self) -> int:
        return sum(a.nbytes for lst in (self.frames, self.geom, self.vel) for a in lst)

    extra_nbytes = nbytes

    def plots(self, writer) -> None:
        if self._store is not None:   # streamed: every frame is on disk already
            self._store.close()
            self._store = None
            return
        if self.path is None:
            self.trajectory().save(writer.dir / self.filename)


def ReplaySimulation(model, trajectory: "Trajectory", loop: bool = False,
                     loop_start_s: float | None = None, time_step_s: float = 1e-3, **kw) -> Simulation:
    """A Simulation whose positions follow a stored trajectory (integrators.Replay)."""
    kw.pop("kernel", None)
    kw.pop("dt", None)
    kw.pop("unsafe", None)
    return Simulation(model, integrator=Replay(trajectory, loop, loop_start_s, time_step_s),
                      kernel="parallel", **kw)


def replay(model, trajectory: Trajectory, modules, duration_s: float | None = None,
           loop: bool = False, loop_start_s: float | None = None, on_sample=None,
           sample_every_s: float | None = None) -> Simulation:
    """Run `modules` on a stored trajectory; `on_sample(sim)` is called every sample_every_s."""
    m = dataclasses.replace(model, modules=list(modules))
    sim = ReplaySimulation(m, trajectory, loop=loop, loop_start_s=loop_start_s)
    end = float(trajectory.times_s[-1]) if duration_s is None else float(duration_s)
    if not loop and end > trajectory.times_s[-1] + 0.5 * trajectory.interval_s:
        raise SSFInputError(f"duration {end} s exceeds the stored trajectory ({trajectory.times_s[-1]} s); "
                            "pass loop=True to repeat it")
    every = sample_every_s or end
    n_total = int(round(end / sim.dt))
    per = max(1, int(round(every / sim.dt)))
    done = 0
    if on_sample:
        on_sample(sim)
    while done < n_total:
        k = min(per, n_total - done)
        sim.advance(k)
        done += k
        if on_sample:
            on_sample(sim)
    return sim


def scene_simulation(frozen: bool = False, trajectory: str = "", loop: bool = True,
                     loop_start_s: float | None = None):
    """Scene-edge helper: the Setup.simulation factory for a static bed (`frozen`), a replay of a
    stored trajectory file (post-processing), or None (the coupled DEM)."""
    if trajectory:
        traj = Trajectory.load(trajectory)
        return lambda model, **kw: ReplaySimulation(model, traj, loop=loop, loop_start_s=loop_start_s, **kw)
    return FrozenSimulation if frozen else None


def parse_floats(text: str, what: str) -> tuple:
    """'0.01, 0.03' -> (0.01, 0.03); SSFInputError naming `what` otherwise."""
    try:
        return tuple(float(v) for v in str(text).replace(";", ",").split(",") if v.strip())
    except ValueError:
        raise SSFInputError(f"{what} = {text!r} must be a comma-separated list of numbers") from None
