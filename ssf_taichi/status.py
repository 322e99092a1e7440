"""Where runs stand, read from their folders without touching them (`python -m ssf_taichi status`).

Contract: `run_status(folder) -> dict` reads a run folder's summary.json (and the last row of
its metrics.csv, which a running run writes more often than its checkpoints) and returns:
  run (folder), scene, status (completed / running / interrupted / failed; a killed run still
  says running), simulated_s and planned_s (simulated time reached and asked for, s),
  rotations_done / rotations_planned (drums and mixers), fraction (-), dem_wall_s (DEM
  stepping wall time so far, s; up to the last checkpoint for a run under way), rate (simulated
  s per wall s: since the last resume where the checkpoint is newer than it, else over the
  whole run, resumes included), eta_s (the rest at that rate, s;
  None when finished or unknown), checkpoint_age_s (s since the last checkpoint was written,
  by its file time), error (for a failed run).
`folder_status(path) -> list[dict]`: one run folder, a sweep folder (its runs/<name>/), or a
folder of such folders (e.g. the validation scripts' outputs/validate_drum3d/<case>/runs/...),
every run folder found below `path` at most three levels down, in name order, and, for every
sweep folder there (sweep.csv), a row with status 'not started' for each run its wall-time
limit (--max-hours) left unstarted (no folder yet; the same sweep command starts it).
`format_rows(rows) -> str`: the table the command prints.
A path without any run folder is an SSFInputError naming it.
"""
from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

from .errors import SSFInputError

#: a run folder holds this
SUMMARY = "summary.json"


def _last_metrics_time(folder: Path) -> float | None:
    f = folder / "metrics.csv"
    if not f.is_file():
        return None
    last = None
    with open(f, newline="") as fh:
        for row in csv.DictReader(fh):
            last = row
    try:
        return float(last["time_s"]) if last else None
    except (KeyError, TypeError, ValueError):
        return None


def run_status(folder) -> dict:
    folder = Path(folder)
    try:
        s = json.loads((folder / SUMMARY).read_text())
    except (OSError, ValueError) as e:
        raise SSFInputError(f"status: {folder} has no readable {SUMMARY} ({e}); allowed: a run folder") from e
    planned = s.get("duration_s")
    ck = dict(s.get("checkpoint") or {})
    if s.get("status") != "completed" and ck.get("wall_time_s") is None:
        from .checkpoint import read_progress   # a summary from before it carried the wall time
        ck.update(read_progress(folder / (ck.get("file") or "checkpoint.npz")) or {})
    done = s.get("status") == "completed"
    if done:
        sim_t = s.get("simulated_time_s")
        wall = s.get("wall_time_s")
    else:
        reached = [v for v in (_last_metrics_time(folder), ck.get("time_s")) if v is not None]
        sim_t = max(reached) if reached else 0.0
        wall = ck.get("wall_time_s")
    rate = None
    if wall and ck.get("time_s") is not None and not done:
        rate = ck["time_s"] / wall
        last = (s.get("resumed") or [{}])[-1]
        # since the last resume (this session's machine load), where the checkpoint is newer
        if last.get("from_wall_time_s") is not None and wall > last["from_wall_time_s"] \
                and ck["time_s"] > last["from_time_s"]:
            rate = (ck["time_s"] - last["from_time_s"]) / (wall - last["from_wall_time_s"])
    elif wall and sim_t:
        rate = sim_t / wall
    rot_planned = s.get("rotations")
    rot_done = sim_t * rot_planned / planned if (rot_planned and planned and sim_t is not None) else None
    frac = min(1.0, sim_t / planned) if (planned and sim_t is not None) else None
    eta = None
    if not done and rate and planned is not None and sim_t is not None:
        eta = max(0.0, planned - sim_t) / rate
    ck_file = folder / (ck.get("file") or "checkpoint.npz")
    age = time.time() - ck_file.stat().st_mtime if ck_file.is_file() else None
    if done and s.get("stopped_early"):
        frac = 1.0
    return dict(run=str(folder), scene=s.get("scene"), status=s.get("status"), simulated_s=sim_t,
                planned_s=planned, rotations_done=rot_done, rotations_planned=rot_planned, fraction=frac,
                dem_wall_s=wall, rate=rate, eta_s=eta, checkpoint_age_s=age,
                stopped_early=bool(s.get("stopped_early")), error=s.get("error"))


def _find(path: Path, marker: str, depth: int = 3) -> list[Path]:
    """Folders holding `marker` at `path` or up to `depth` levels below it, in name order; the
    walk does not enter run folders (summary.json) or runs set aside (.previous)."""
    if (path / marker).is_file():
        return [path]
    if depth == 0 or not path.is_dir() or (path / SUMMARY).is_file():
        return []
    from .sweep import set_aside
    found = []
    for sub in sorted(p for p in path.iterdir() if p.is_dir() and not set_aside(p.name)):
        found += _find(sub, marker, depth - 1)
    return found


def _not_started(sweep: Path) -> list[dict]:
    """Rows for the runs of a sweep folder that its sweep.csv lists as not started (no folder)."""
    from .sweep import NOT_STARTED
    try:
        scene = json.loads((sweep / "sweep.json").read_text()).get("scene")
    except (OSError, ValueError):
        scene = None
    out = []
    with open(sweep / "sweep.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            folder = sweep / "runs" / (row.get("run") or "")
            if row.get("status") == NOT_STARTED and row.get("run") and not (folder / SUMMARY).is_file():
                out.append(dict(run=str(folder), scene=Path(str(scene)).stem if scene else "-",
                                status=NOT_STARTED, simulated_s=None, planned_s=None, rotations_done=None,
                                rotations_planned=None, fraction=None, dem_wall_s=None, rate=None,
                                eta_s=None, checkpoint_age_s=None, stopped_early=False, error=None))
    return out


def folder_status(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        raise SSFInputError(f"status: {path} does not exist; allowed: a run folder, a sweep folder or a "
                            "folder of them")
    rows = [run_status(f) for f in _find(path, SUMMARY)]
    rows += [r for sw in _find(path, "sweep.csv") for r in _not_started(sw)]
    if not rows:
        raise SSFInputError(f"status: {path} holds no run folder (a folder with {SUMMARY}) within three "
                            "levels; allowed: a run folder, a sweep folder or a folder of them")
    return sorted(rows, key=lambda r: r["run"])


def _dur(s) -> str:
    if s is None or not math.isfinite(s):
        return "-"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def format_rows(rows: list, root=None) -> str:
    root = Path(root) if root is not None else None
    out = []
    for r in rows:
        name = r["run"]
        if root is not None and Path(name) != root:
            name = str(Path(name).relative_to(root))
        def num(v, spec):
            return "-" if v is None else format(v, spec)
        if r["status"] == "not started":
            out.append(f"{name}: {r['scene']} not started (left by the sweep's --max-hours limit; the same "
                       "command starts it)")
            continue
        if r["rotations_planned"]:
            where = f"{num(r['rotations_done'], '.2f')} / {r['rotations_planned']:.3g} rotations"
        else:
            where = f"{num(r['simulated_s'], '.4g')} / {num(r['planned_s'], '.4g')} s"
        if r["stopped_early"]:
            where += " (its stop rule ended it)"
        rate = "-" if not r["rate"] else f"{r['rate'] * 3600:.3g} s simulated per wall hour"
        tail = (f", ETA {_dur(r['eta_s'])} at that rate" if r["eta_s"] is not None else "")
        ck = (f", checkpoint {_dur(r['checkpoint_age_s'])} old" if r["status"] != "completed"
              and r["checkpoint_age_s"] is not None else "")
        err = f": {r['error']}" if r["status"] == "failed" and r["error"] else ""
        out.append(f"{name}: {r['scene']} {r['status']}{err}, {where}, DEM {_dur(r['dem_wall_s'])}, "
                   f"{rate}{tail}{ck}")
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    if len(rows) > 1:
        out.append(f"{len(rows)} runs: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    return "\n".join(out)
