"""Run folder writer: the output contract.

Contract: `RunWriter(out_dir)` creates the folder and writes, incrementally so an interrupted run
keeps what it wrote:
  metrics.csv   one row per metric sample, flushed at once; columns fixed by the first row,
  summary.json  rewritten atomically at start (status 'running'), on failure ('failed', with
                the error) and at the end ('completed'),
  plots/*.png   written by the driver at the end (and on failure, from what was recorded).
"""
from __future__ import annotations

import csv
import json
import math
import os
from datetime import datetime
from pathlib import Path

import numpy as np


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


class RunWriter:
    def __init__(self, out_dir: str | Path):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "plots").mkdir(exist_ok=True)
        self._csv = None
        self._writer = None
        self.columns = None
        self.rows: list[dict] = []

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
        path = self.dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_clean(data), indent=2, sort_keys=False))
        os.replace(tmp, path)

    def close(self):
        if self._csv:
            self._csv.close()
            self._csv = None
