"""HDF5 trajectory files: written frame by frame as a run goes, read lazily (h5py).

Contract
  File layout (format attribute "ssf_taichi.trajectory/1"): datasets
      times_s (F,) float64; x (F, N, dim); optional v (F, N, dim) and geom_x (F, G, dim): each
      extendable along F, one frame per chunk, gzip-compressed (level 4, byte shuffle);
      radius (N,) float64; optional tag (N,) int32; attribute meta_json (JSON text).
  `TrajectoryWriter(path, radius, dim, dtype=float64, velocities=False, n_geometry=0, tag=None,
      meta=None, keep_frames=0)`: `append(t, x, v=None, geom_x=None)` adds one frame and flushes,
      so a run that stops keeps every frame written; `close()` (idempotent). With keep_frames = k
      > 0 (a resumed run) an existing file of the same layout is continued after its first k
      frames (later ones, written after the checkpoint, are dropped); otherwise it is replaced. `file` is the open h5py.File
      (readable while writing: `open_arrays(writer.file)`).
  `open_arrays(path_or_file) -> dict(times_s (numpy), x, v, geom_x (h5py.Dataset or None: read
      on indexing, `x[k]` is one frame), radius, tag (numpy), meta (dict or None), file)`.
  `read_checked(path, what)`: `open_arrays` plus the checks of a stored trajectory (times_s
      strictly increasing, x (F, N, 2 or 3), radius (N,) > 0, matching v / geom_x / tag shapes,
      finite values, checked block by block); SSFInputError naming `what` and the file otherwise.
  `is_hdf5(path)`: the file starts with the HDF5 signature.
  `frame_blocks(n_frames, bytes_per_frame, max_bytes)`: (start, stop) ranges of frames whose
      arrays stay under max_bytes together (at least one frame each).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMAT = "ssf_taichi.trajectory/1"
MAX_BLOCK_BYTES = 64 * 2 ** 20
_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def is_hdf5(path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == _SIGNATURE
    except OSError:
        return False


def frame_blocks(n_frames: int, bytes_per_frame: int, max_bytes: int = MAX_BLOCK_BYTES):
    per = max(1, int(max_bytes // max(int(bytes_per_frame), 1)))
    for a in range(0, int(n_frames), per):
        yield a, min(int(n_frames), a + per)


class TrajectoryWriter:
    def __init__(self, path, radius, dim: int, dtype=np.float64, velocities: bool = False,
                 n_geometry: int = 0, tag=None, meta: dict | None = None, keep_frames: int = 0):
        import h5py
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        radius = np.asarray(radius, float)
        n, self.dim, self.dtype = len(radius), int(dim), np.dtype(dtype)
        if keep_frames > 0 and self._continue(n, velocities, int(n_geometry), int(keep_frames)):
            return
        self.file = f = h5py.File(self.path, "w")
        f.attrs["format"] = FORMAT
        if meta:
            f.attrs["meta_json"] = json.dumps(meta)
        f.create_dataset("radius", data=radius)
        if tag is not None:
            f.create_dataset("tag", data=np.asarray(tag, np.int32))
        f.create_dataset("times_s", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(1024,))
        opts = dict(compression="gzip", compression_opts=4, shuffle=True)
        self.x = f.create_dataset("x", shape=(0, n, dim), maxshape=(None, n, dim), dtype=self.dtype,
                                  chunks=(1, max(n, 1), dim), **opts)
        self.v = (f.create_dataset("v", shape=(0, n, dim), maxshape=(None, n, dim), dtype=self.dtype,
                                   chunks=(1, max(n, 1), dim), **opts) if velocities else None)
        g = int(n_geometry)
        self.g = (f.create_dataset("geom_x", shape=(0, g, dim), maxshape=(None, g, dim), dtype=self.dtype,
                                   chunks=(1, g, dim), **opts) if g else None)
        self.frames = 0

    def _continue(self, n, velocities, g, keep) -> bool:
        import h5py
        if not is_hdf5(self.path):
            return False
        f = h5py.File(self.path, "a")
        ok = (f.attrs.get("format") == FORMAT and "x" in f and f["x"].shape[1:] == (n, self.dim)
              and f["x"].shape[0] >= keep and ("v" in f) == bool(velocities)
              and (g == 0) == ("geom_x" not in f) and (g == 0 or f["geom_x"].shape[1] == g))
        if not ok:
            f.close()
            return False
        self.file = f
        self.x, self.v, self.g = f["x"], f.get("v"), f.get("geom_x")
        for ds in (f["times_s"], self.x, self.v, self.g):
            if ds is not None:
                ds.resize((keep,) + ds.shape[1:])
        self.frames = keep
        f.flush()
        return True

    def append(self, t: float, x, v=None, geom_x=None) -> None:
        k = self.frames
        f = self.file
        f["times_s"].resize((k + 1,))
        f["times_s"][k] = float(t)
        for ds, a in ((self.x, x), (self.v, v), (self.g, geom_x)):
            if ds is None:
                continue
            ds.resize((k + 1,) + ds.shape[1:])
            ds[k] = np.asarray(a, self.dtype).reshape(ds.shape[1:])
        self.frames = k + 1
        f.flush()

    def flush(self) -> None:
        if self.file:
            self.file.flush()

    def close(self) -> None:
        if self.file:
            self.file.close()


def open_arrays(src) -> dict:
    import h5py
    f = src if isinstance(src, h5py.File) else h5py.File(src, "r")
    meta = json.loads(f.attrs["meta_json"]) if "meta_json" in f.attrs else None
    get = lambda k: f[k] if k in f else None  # noqa: E731
    return dict(times_s=np.asarray(f["times_s"][:], float), x=f["x"], v=get("v"), geom_x=get("geom_x"),
                radius=np.asarray(f["radius"][:], float),
                tag=np.asarray(f["tag"][:]) if "tag" in f else None, meta=meta, file=f)


def read_checked(path, what: str = "trajectory") -> dict:
    from ..validate import refuse
    path = Path(path)
    allowed = "a trajectory file written by a run that stores one (HDF5 .h5, or .npz of older runs)"
    if not path.is_file():
        refuse(what, str(path), allowed, "does not exist" if not path.exists() else "is not a file")
    try:
        d = open_arrays(path)
    except Exception as e:  # noqa: BLE001 - truncated or foreign file
        refuse(what, str(path), allowed, f"is not a readable trajectory ({type(e).__name__}: {e})")

    def bad(problem):
        d["file"].close()
        refuse(what, str(path), allowed, problem)
    t, x, r = d["times_s"], d["x"], d["radius"]
    if t.ndim != 1 or len(t) == 0:
        bad(f"times_s has shape {t.shape}, not (frames,) with frames >= 1")
    if x.ndim != 3 or x.shape[0] != len(t) or x.shape[2] not in (2, 3):
        bad(f"x has shape {x.shape}, not (frames={len(t)}, grains, 2 or 3)")
    if r.shape != (x.shape[1],) or not np.all(r > 0) or not np.all(np.isfinite(r)):
        bad(f"radius has shape {r.shape} (not ({x.shape[1]},)) or a value <= 0 m")
    if not np.all(np.isfinite(t)) or (len(t) > 1 and not np.all(np.diff(t) > 0)):
        bad("times_s holds NaN or inf, or does not increase strictly")
    for k in ("v", "geom_x"):
        a = d[k]
        if a is not None and (a.ndim != 3 or a.shape[0] != len(t) or a.shape[2] != x.shape[2]
                              or (k == "v" and a.shape != x.shape)):
            bad(f"{k} has shape {a.shape} (x: {x.shape})")
    if d["tag"] is not None and d["tag"].shape != (x.shape[1],):
        bad(f"tag has shape {d['tag'].shape}, not ({x.shape[1]},)")
    arrays = [a for a in (x, d["v"], d["geom_x"]) if a is not None]
    per_frame = sum(int(np.prod(a.shape[1:])) * a.dtype.itemsize for a in arrays)
    for a0, a1 in frame_blocks(len(t), per_frame):
        for a in arrays:
            if not np.all(np.isfinite(a[a0:a1])):
                bad(f"{a.name.strip('/')} holds NaN or inf (frames {a0}..{a1 - 1})")
    return d
