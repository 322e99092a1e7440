"""Run folder writer: the output contract.

Contract: `prepare_out_dir(out, overwrite, resume)` checks the run folder before any work (an
existing file or a path below a file, a non-empty folder (a previous run, RUN_MARKERS, or any
other file but OWN_FILES, the sweep's run log) without --overwrite/--resume, a folder that
cannot be written: SSFInputError naming --out) and creates it; it returns the folders it
created, so a run refused before it starts can remove them again (`remove_created`).
`clean_run_dir(out)` (--overwrite, once the new run is ready to start) empties the folder but
for OWN_FILES.
`RunWriter(out_dir, rows=None)` writes, incrementally so an interrupted run keeps what it wrote:
  metrics.csv   one row per metric sample, flushed at once; columns fixed by the first row
                (`rows`: the rows of a resumed run, written again first),
  summary.json  rewritten atomically (temp file, fsync, os.replace: valid JSON at every moment,
                also if the process is killed) at start (status 'running'), at checkpoints, on
                failure or interruption ('failed' / 'interrupted', with the error) and at the
                end ('completed'),
  plots/*.png   written by the driver at the end (and on failure, from what was recorded).
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
from datetime import datetime
from pathlib import Path

import numpy as np

from ..errors import SSFInputError

#: what marks a folder as holding a run
RUN_MARKERS = ("summary.json", "metrics.csv", "checkpoint.npz", "frames")
#: files a caller may put into the folder before the run (the sweep's run log)
OWN_FILES = ("log.txt",)
OUT_ALLOWED = ("a new or empty folder; a non-empty one with --overwrite (emptied once the new run "
               "is ready to start) or, for a stopped run, --resume (continues it)")


def default_out_dir(scene: str, root: str | Path = "outputs") -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{scene}-{stamp}"
    out, k = base, 1
    while out.exists():
        out = Path(f"{base}-{k}")
        k += 1
    return out


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _refuse(value, why, allowed=OUT_ALLOWED, name="--out"):
    raise SSFInputError(f"{name} = {str(value)!r} {why}; allowed: {allowed}")


def holds_run(out) -> bool:
    out = Path(out)
    return out.is_dir() and any((out / m).exists() for m in RUN_MARKERS)


def prepare_out_dir(out, overwrite: bool = False, resume: bool = False) -> list[Path]:
    """Check and create the run folder; see the module docstring."""
    out = Path(out)
    if overwrite and resume:
        _refuse(out, "is given with both --overwrite and --resume", "one of them")
    if out.exists() and not out.is_dir():
        _refuse(out, "is an existing file")
    anc = out
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        _refuse(out, f"lies below the file {str(anc)!r}")
    name = "--resume" if resume else "--out"
    if resume:
        if not out.is_dir():
            _refuse(out, "does not exist", "the folder of a run that wrote a checkpoint", name)
    elif not overwrite and out.is_dir():
        found = [m for m in RUN_MARKERS if (out / m).exists()]
        other = sorted(p.name for p in out.iterdir() if p.name not in OWN_FILES and p.name not in found)
        if found:
            _refuse(out, f"holds a previous run ({', '.join(found)})")
        if other:
            _refuse(out, f"is not empty ({', '.join(other[:3])}{', ...' if len(other) > 3 else ''})")
    created = []
    missing = []
    p = out
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        probe = out / f".write_test_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        remove_created(created)
        _refuse(out, f"cannot be written ({e.strerror or e})", "a folder this user can write", name)
    return created


def clean_run_dir(out) -> None:
    """Empty the folder (--overwrite), but for OWN_FILES."""
    out = Path(out)
    if not out.is_dir():
        return
    for item in out.iterdir():
        if item.name in OWN_FILES:
            continue
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        else:
            item.unlink()


def remove_created(created: list[Path]):
    """Remove the folders `prepare_out_dir` created, deepest first, if they are still empty."""
    for d in reversed(created):
        try:
            d.rmdir()
        except OSError:
            break


def write_json_atomic(path: Path, data) -> None:
    """JSON to `path` via a temp file, fsync and os.replace: readers see the old or the new file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(json.dumps(_clean(data), indent=2, sort_keys=False))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class RunWriter:
    def __init__(self, out_dir: str | Path, rows: list[dict] | None = None):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "plots").mkdir(exist_ok=True)
        self._csv = None
        self._writer = None
        self.columns = None
        self.rows: list[dict] = []
        for r in rows or []:   # a resumed run: the rows written before the checkpoint, again
            self.metric(r)

    def metric(self, row: dict):
        if self._writer is None:
            self.columns = list(row)
            self._csv = open(self.dir / "metrics.csv", "w", newline="")
            self._writer = csv.DictWriter(self._csv, fieldnames=self.columns, extrasaction="ignore")
            self._writer.writeheader()
        clean = {k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                 for k, v in row.items()}
        self._writer.writerow(clean)
        self._csv.flush()
        self.rows.append(dict(row))

    def column(self, name: str) -> np.ndarray:
        """Values of one metric as floats (nan where missing or blank)."""
        def num(v):
            try:
                return float(v)
            except (TypeError, ValueError):
                return np.nan
        return np.array([num(r.get(name)) for r in self.rows], dtype=float)

    def summary(self, data: dict):
        write_json_atomic(self.dir / "summary.json", data)

    def close(self):
        if self._csv:
            self._csv.close()
            self._csv = None
