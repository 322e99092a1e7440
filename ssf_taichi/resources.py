"""Memory and time a run will need, estimated from sizes alone (nothing is allocated).

Contract:
  `sizes(n, ng, dim, lo, hi, cell_size, ...)` bytes of the device fields a Simulation of n
      grains and ng geometry particles in the grid box lo..hi (m) with cells of `cell_size` (m)
      allocates: state, cell grid, neighbour lists, force-term buffers (the same formulas as
      State/CellGrid/VerletList.nbytes), plus the host's share (Taichi runtime, numpy copies);
  `estimate(model, ...)` the same for a built Model and the run's length, modules and frames
      (a module may define `estimate_nbytes(model, real_bytes)`; otherwise an allowance of
      MODULE_BYTES_PER_GRAIN is counted; stored trajectories are counted frame by frame), the
      DEM time at REFERENCE_NS_PER_GRAIN_STEP (`dem_time`: per kernel and thread count), and
      `driver`: the part that dominates;
  `available_memory()` -> (bytes or None, source): env SSF_MEMORY_AVAILABLE (bytes), psutil,
      /proc/meminfo MemAvailable, os.sysconf, in this order;
  `check_fits(total_bytes, what, advice)` raises SSFInputError when the total exceeds
      FIT_FRACTION of the available memory; the message names `what` and `advice`.
All sizes are bytes, times seconds.
"""
from __future__ import annotations

import math
import os

from .constants import SKIN_FRACTION
from .errors import SSFInputError

#: neighbour-list capacities per grain (as engine.CAP_PAIRS / CAP_GEOMETRY)
CAP_PAIRS = {2: 12, 3: 24}
CAP_GEOMETRY = {2: 10, 3: 20}
#: Taichi runtime, Python, numpy, matplotlib: resident before the first field (measured
#: 210-290 MB for a 30-grain run on the 2-core reference machine)
HOST_BASE_BYTES = 350 * 2 ** 20
#: allowance for a physics module that does not estimate itself (a dozen float64 fields)
MODULE_BYTES_PER_GRAIN = 128
#: the measured cost of the serial CPU kernel (README: 38-78 ns per grain-step on 2 cores)
REFERENCE_NS_PER_GRAIN_STEP = 50.0
#: the partitioned kernel's gain per thread (README, 2-core machine: 1.7x on the 36k box, 1.8x
#: on the thesis drum3d with 2 threads); the parallel kernel gains about nothing on a CPU
PARTITIONED_GAIN_PER_THREAD = 0.9
#: a run is refused above this share of the available memory
FIT_FRACTION = 0.8
SCAN_BLOCK = 1024


def gib(b: float) -> str:
    return f"{b / 2 ** 30:.3g} GiB" if b >= 2 ** 28 else f"{b / 2 ** 20:.3g} MiB"


def grid_cells(lo, hi, cell_size: float) -> int:
    """Cells of the dense grid over lo..hi (as CellGrid: one extra cell per axis, >= 3)."""
    return int(math.prod(max(3, int(math.ceil((h - l) / cell_size)) + 1) for l, h in zip(lo, hi)))


def sizes(n: int, ng: int, dim: int, lo, hi, cell_size: float, real_bytes: int = 8,
          rotation: bool = False, predicted: bool = True, predicted_all: bool = False,
          parallel: bool = False, geometry_capacity: int | None = None) -> dict:
    """Bytes of a Simulation's device fields (see the module docstring)."""
    b, d = int(real_bytes), int(dim)
    s = 1 if d == 2 else 3
    N, NT = max(n, 1), max(n + ng, 1)
    state = (2 * NT * d + N * d + NT + N + N) * b + NT * 4
    if predicted:
        state += N * d * b
    if rotation:
        state += (2 + (1 if predicted_all else 0)) * N * s * b + N * b
    state += ng * (d * b + 4)
    cells = grid_cells(lo, hi, cell_size)
    grid = 4 * (3 * cells + 1 + (cells + SCAN_BLOCK - 1) // SCAN_BLOCK + 2 * NT)
    cap = CAP_PAIRS[d]
    gcap = (geometry_capacity or CAP_GEOMETRY[d]) if ng else 1
    lists = 4 * N * (cap + gcap + 2 + ((cap + 4) + 2 if parallel else 0)) + d * b * NT
    terms = N * cap * b * (d + (s if rotation else 0)) if parallel else 0
    # host: numpy copies made while sampling (state() of x, v, radius, tag, w) and set-up
    host = HOST_BASE_BYTES + 8 * NT * (4 * d + 4)
    return dict(state_bytes=state, grid_bytes=grid, neighbour_list_bytes=lists,
                force_term_bytes=terms, host_bytes=host, grid_cells=cells,
                particles=n, geometry_particles=ng)


def _model_cell(model) -> tuple[float, tuple, tuple]:
    """Cell size and grid box a Simulation of `model` uses (engine: skin and _make_grid)."""
    import numpy as np
    rmax = float(max(np.max(model.radius, initial=0.0), np.max(model.geom_radius, initial=0.0),
                     model.material.radius))
    skin = max(0.0, min(SKIN_FRACTION * 2 * rmax, model.cell_size - 2 * rmax))
    h0 = model.cell_size
    h = max(h0, 2 * rmax + skin)
    lo = tuple(c + h0 - h for c in model.lo)
    hi = tuple(c - h0 + h for c in model.hi)
    return h, lo, hi


def _trajectory_bytes(module, model, duration_s: float) -> int:
    import numpy as np
    iv = getattr(module, "interval_s", None) or 0.0
    frames = int(duration_s / iv) + 2 if iv > 0 else 1
    item = np.dtype(getattr(module, "dtype", np.float64)).itemsize
    per = model.n_grains * model.dim * item * (2 if getattr(module, "velocities", False) else 1)
    if getattr(module, "geometry", True):
        per += model.n_geometry * model.dim * item
    return frames * per * 2   # the list of frames, and the stacked copy written at the end


def dem_time(n_grains: int, n_geometry: int, steps: int, kernel: str = "serial", threads: int = 1) -> dict:
    """dem_time_s: rough DEM time (s) of `steps` steps with `kernel` on `threads` CPU threads
    (geometry particles count 0.3 grain each), and dem_time_note saying what it assumes."""
    ns = REFERENCE_NS_PER_GRAIN_STEP
    how = "serial kernel"
    if kernel == "partitioned" and threads > 1:
        ns /= PARTITIONED_GAIN_PER_THREAD * threads
        how = f"partitioned kernel, {threads} threads"
    elif kernel != "serial":
        how = f"{kernel} kernel, as serial"
    return dict(dem_time_s=steps * (n_grains + 0.3 * n_geometry) * ns * 1e-9,
                dem_time_note=f"rough: {ns:.3g} ns per grain-step ({how}, reference 2-core CPU); "
                              "JIT, settling, rendering not included")


def estimate(model, precision: str = "f64", kernel: str | None = None, duration_s: float = 0.0,
             dt: float | None = None, n_frames: int = 0, view_px: int = 480) -> dict:
    """Memory (bytes) and DEM time (s) of running `model` for `duration_s` at step `dt`."""
    mat = model.material
    b = 8 if precision == "f64" else 4
    h, lo, hi = _model_cell(model)
    parallel = kernel == "parallel"
    out = sizes(model.n_grains, model.n_geometry, model.dim, lo, hi, h, b,
                rotation=bool(mat.rotation),
                predicted=mat.velocity_estimate in ("predicted", "predicted_all"),
                predicted_all=mat.velocity_estimate == "predicted_all", parallel=parallel,
                geometry_capacity=model.info.get("geometry_capacity"))
    mod_bytes, traj_bytes = 0, 0
    per_module = {}
    for m in model.modules:
        if m.name == "trajectory":
            nb = _trajectory_bytes(m, model, duration_s)
            traj_bytes += nb
        elif hasattr(m, "estimate_nbytes"):
            nb = int(m.estimate_nbytes(model, b))
            mod_bytes += nb
        else:
            nb = MODULE_BYTES_PER_GRAIN * max(model.n_grains, 1)
            mod_bytes += nb
        per_module[m.name] = nb
    frame_bytes = 4 * 3 * view_px * view_px if n_frames or view_px else 0  # image buffers while rendering
    out.update(module_bytes=mod_bytes, modules=per_module, trajectory_bytes=traj_bytes,
               frame_buffer_bytes=frame_bytes,
               frames_disk_bytes=int(n_frames) * view_px * view_px // 4)   # PNG of a mostly white frame
    device = (out["state_bytes"] + out["grid_bytes"] + out["neighbour_list_bytes"]
              + out["force_term_bytes"] + mod_bytes)
    out["device_bytes"] = device
    out["total_bytes"] = device + out["host_bytes"] + traj_bytes + frame_bytes
    steps = int(round(duration_s / dt)) if dt else 0
    out["steps"] = steps
    out.update(dem_time(model.n_grains, model.n_geometry, steps, kernel or "serial", 1))
    parts = {"grid": out["grid_bytes"], "trajectory": traj_bytes,
             "particles": out["state_bytes"] + out["neighbour_list_bytes"] + out["force_term_bytes"] + mod_bytes}
    out["driver"] = max(parts, key=parts.get)
    return out


def available_memory() -> tuple[int | None, str]:
    """Memory a new run may use (bytes) and where the number comes from."""
    env = os.environ.get("SSF_MEMORY_AVAILABLE")
    if env:
        try:
            v = float(env)
            if math.isfinite(v) and v > 0:
                return int(v), "SSF_MEMORY_AVAILABLE"
        except ValueError:
            pass
    try:
        import psutil
        return int(psutil.virtual_memory().available), "psutil"
    except Exception:  # not installed, or no /proc in a sandbox
        pass
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "/proc/meminfo"
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "sysconf"
    except (ValueError, OSError, AttributeError):
        return None, "unknown"


def check_fits(total_bytes: float, what: str, advice: str) -> dict:
    """Refuse (SSFInputError) when `total_bytes` exceeds FIT_FRACTION of the available memory.
    Returns dict(available_bytes, source)."""
    avail, src = available_memory()
    if avail is not None and total_bytes > FIT_FRACTION * avail:
        raise SSFInputError(f"{what} needs about {gib(total_bytes)}, more than {FIT_FRACTION:.0%} of "
                            f"the {gib(avail)} available ({src}); allowed: a run within "
                            f"{gib(FIT_FRACTION * avail)}: {advice}")
    return dict(available_bytes=avail, source=src)


def check_bed(n: int, dim: int, lo, hi, d: float, region: str) -> None:
    """Before a bed of n grains of diameter d (m) is generated in the box lo..hi (m) and settled:
    refuse when settling it would not fit the machine (SSFInputError naming n_particles or the
    region, whichever drives the memory)."""
    h = d * (1.0 + SKIN_FRACTION)
    pad = [2 * h] * len(lo)
    s = sizes(n, 0, dim, [a - p for a, p in zip(lo, pad)], [b + p for b, p in zip(hi, pad)], h)
    total = s["state_bytes"] + s["grid_bytes"] + s["neighbour_list_bytes"] + s["host_bytes"] + 48 * dim * n
    if s["grid_bytes"] > s["state_bytes"] + s["neighbour_list_bytes"]:
        what = f"the cell grid of the {region} ({s['grid_cells']:.3g} cells)"
        advice = "reduce the size of the container (diameter, length, width)"
    else:
        what = f"n_particles = {n} grains in the {region}"
        advice = "reduce n_particles"
    check_fits(total, what, advice)
