"""Checkpoints: the complete state of a running Simulation and of the run driver, in one file.

Contract:
  `snapshot(sim)` -> (fields, host): every Taichi field reachable from the Simulation and its
      physics modules (state incl. module fields and bonds, cell grid, neighbour lists, force-term
      buffers, contact sets) as numpy arrays, and every plain host attribute of those objects
      (step count, time origin, dt, schedule triggers' next firing times, module counters and
      histories, stored trajectory frames; numpy Generators as their bit-generator state), keyed
      by attribute path ("s.x", "schedule.entries[2][0].next_t", "modules[0].count"). Frozen
      dataclasses (the Model, Material, parameter sets) are not part of the state.
  `restore(sim, fields, host)` writes them into a Simulation built from the same scene and
      parameters (shapes are checked; a mismatch is an SSFInputError naming the field). The
      restored run continues exactly as the saved one would have (same fields, same neighbour
      list, same step count: bit for bit on the deterministic kernels). A checkpoint of the
      other kernel, or of the partitioned kernel with another partition count (another thread
      count picks either), restores without what only that kernel builds (the parts each
      object names in `KERNEL_SPECIFIC`) and rebuilds the neighbour list: the run then follows
      to round-off; so does one from an older version that lacks some neighbour-list field.
  `save(path, sim, run_state, meta)` writes fields, host state, the driver's `run_state` (metrics
      rows, frames written, analysis state) and JSON `meta` (scene, arguments, versions) to one
      .npz via a temp file, fsync and os.replace: the file on disk is always a complete
      checkpoint. `load(path)` -> dict(fields, host, run_state, meta); the host parts are
      unpickled with a restricted unpickler (numpy arrays and builtin containers only).
"""
from __future__ import annotations

import copy
import dataclasses
import io
import json
import os
import pickle
from pathlib import Path

import numpy as np

from .errors import SSFInputError

FILE_NAME = "checkpoint.npz"
FORMAT = 1
_OURS = ("ssf_taichi", "scenes", "ssf_scene_")


def _is_field(v) -> bool:
    try:
        from taichi.lang.field import Field
    except ImportError:  # pragma: no cover
        return False
    return isinstance(v, Field)


def _is_plain(v, depth=0) -> bool:
    if depth > 6:
        return False
    if v is None or isinstance(v, (bool, int, float, complex, str, bytes, np.generic)):
        return True
    if isinstance(v, np.ndarray):
        return v.dtype != object
    if isinstance(v, (list, tuple, set, frozenset)):
        return all(_is_plain(x, depth + 1) for x in v)
    if isinstance(v, dict):
        return all(_is_plain(k, depth + 1) and _is_plain(x, depth + 1) for k, x in v.items())
    return False


def _is_ours(v) -> bool:
    mod = type(v).__module__ or ""
    if not mod.startswith(_OURS) or not hasattr(v, "__dict__"):
        return False
    if dataclasses.is_dataclass(v) and getattr(v, "__dataclass_params__").frozen:
        return False
    return True


def _walk(sim):
    """(kind, path, owner, name, value) for every field, plain attribute and Generator reachable
    from the simulation and its modules, in a deterministic order; each object once."""
    seen = set()
    out = []

    def visit(obj, path):
        if id(obj) in seen:
            return
        seen.add(id(obj))
        out.append(("object", path, None, None, obj))
        for name, val in list(vars(obj).items()):
            if name == "model":
                continue
            item(obj, name, val, f"{path}.{name}" if path else name)

    def item(owner, name, val, p):
        if _is_field(val):
            if id(val) not in seen:
                seen.add(id(val))
                out.append(("field", p, owner, name, val))
        elif isinstance(val, np.random.Generator):
            out.append(("rng", p, owner, name, val))
        elif owner is not None and _is_plain(val):
            out.append(("plain", p, owner, name, val))
        elif _is_ours(val):
            visit(val, p)
        elif isinstance(val, (list, tuple)):
            for k, x in enumerate(val):
                if not _is_plain(x):
                    item(None, None, x, f"{p}[{k}]")
        elif isinstance(val, dict):
            for k, x in val.items():
                if not _is_plain(x):
                    item(None, None, x, f"{p}[{k!r}]")

    visit(sim, "")
    for k, m in enumerate(sim.model.modules):
        item(None, None, m, f"modules[{k}]")
    return out


def snapshot(sim) -> tuple[dict, dict]:
    import taichi as ti
    ti.sync()
    fields, host = {}, {}
    for kind, path, _owner, _name, val in _walk(sim):
        if kind == "field":
            fields[path] = val.to_numpy()
        elif kind == "rng":
            host[path] = ("rng", copy.deepcopy(val.bit_generator.state))
        elif kind == "plain":
            host[path] = ("plain", copy.deepcopy(val))
    return fields, host


def _expected_shape(fld) -> tuple:
    from taichi.lang.matrix import MatrixField
    if isinstance(fld, MatrixField):
        return tuple(fld.shape) + ((fld.n,) if fld.m == 1 else (fld.n, fld.m))
    return tuple(fld.shape)


def _kernel_parts(sim, fields: dict, host: dict, walked) -> tuple[dict, dict, bool]:
    """A checkpoint of the other kernel (a run resumed where another thread count picks another
    kernel), or one whose run carried the other kernel's buffers: without the parts that the
    objects of the simulation name as kernel-specific (`KERNEL_SPECIFIC`: flags and buffers)
    where this simulation lacks them or the kernels differ; True if the neighbour list must be
    rebuilt. The kernels agree to round-off, so the resumed run follows the saved one to
    round-off."""
    specific = {f"{path}.{name}" if path else name
                for kind, path, _o, _n, obj in walked if kind == "object"
                for name in getattr(obj, "KERNEL_SPECIFIC", ())}
    have = {path for _k, path, *_rest in walked}
    # another kernel, or another layout of it (the partitioned kernel's partition count): any
    # of the Simulation's own kernel-specific values differs from the checkpoint's
    other = any(host[name][1] != getattr(sim, name) for name in getattr(sim, "KERNEL_SPECIFIC", ())
                if name in host and host[name][0] == "plain")
    extra = [k for k in fields if k in specific and k not in have]
    if not other and not extra:
        return fields, host, False
    # another kernel's (or partition count's) buffers are rebuilt or refilled by the next steps
    drop = specific if other else set(extra)
    fields = {k: v for k, v in fields.items() if k not in drop}
    if other:
        host = {k: v for k, v in host.items() if k not in specific}
    return fields, host, True


def restore(sim, fields: dict, host: dict) -> None:
    walked = _walk(sim)
    items = {path: (kind, owner, name, val) for kind, path, owner, name, val in walked}
    fields, host, rebuild = _kernel_parts(sim, fields, host, walked)
    # a checkpoint without some of the neighbour list's fields (written by an older version):
    # its list state is incomplete (e.g. a repair pending with no buckets), so it is rebuilt
    if any(kind == "field" and path.startswith("nl.") and path not in fields
           for kind, path, *_rest in walked):
        rebuild = True
    for path, arr in fields.items():
        if path not in items or items[path][0] != "field":
            raise SSFInputError(f"checkpoint field {path} does not exist in this run's simulation; "
                                "allowed: a checkpoint of the same scene, parameters and code version")
        want = _expected_shape(items[path][3])
        if tuple(arr.shape) != want:
            raise SSFInputError(f"checkpoint field {path} has shape {arr.shape}, this run's {want}; "
                                "allowed: a checkpoint of the same scene and parameters")
    for path, arr in fields.items():
        items[path][3].from_numpy(arr)
    for path, (kind, value) in host.items():
        if path in items and items[path][0] == kind:
            _kind, owner, name, val = items[path]
            if kind == "rng":
                val.bit_generator.state = copy.deepcopy(value)
            else:
                setattr(owner, name, copy.deepcopy(value))
        elif kind == "plain":
            # an attribute set after construction (a cache, a lazily recorded value)
            parent, _, name = path.rpartition(".")
            if name.isidentifier() and parent in items and items[parent][0] == "object":
                obj = items[parent][3]
                if isinstance(getattr(type(obj), name, None), property):
                    continue   # now derived from the object's own settings (an older checkpoint)
                setattr(obj, name, copy.deepcopy(value))
            elif name.isidentifier() and not parent and "." not in path:
                setattr(sim, name, copy.deepcopy(value))
    if rebuild:
        sim.nl.invalidate()


class _SafeUnpickler(pickle.Unpickler):
    """Numpy arrays, numpy scalars and builtin containers only: a checkpoint cannot run code."""
    _ALLOWED = {("builtins", n) for n in ("set", "frozenset", "complex", "slice", "bytearray", "range")}

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        if module.split(".")[0] == "numpy" and name in ("_reconstruct", "ndarray", "dtype", "scalar",
                                                        "_frombuffer", "Generator"):
            return super().find_class(module, name)
        if module.startswith("numpy") and name.endswith("DType"):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"checkpoint holds a {module}.{name}, which is not allowed")


def _pack(obj) -> np.ndarray:
    return np.frombuffer(pickle.dumps(obj, protocol=4), dtype=np.uint8)


def _unpack(arr: np.ndarray):
    return _SafeUnpickler(io.BytesIO(arr.tobytes())).load()


def save(path, sim, run_state: dict, meta: dict) -> Path:
    path = Path(path)
    fields, host = snapshot(sim)
    arrays = {f"f{k}": v for k, v in enumerate(fields.values())}
    arrays["field_paths"] = np.asarray(json.dumps(list(fields)))
    arrays["host"] = _pack(host)
    arrays["run_state"] = _pack(run_state)
    arrays["meta"] = np.asarray(json.dumps(dict(meta, format=FORMAT), default=str))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def read_progress(path) -> dict | None:
    """(step, time_s, wall_time_s) of a checkpoint, read without its fields (None where the
    file is missing or unreadable): for `status` on runs whose summary predates those figures."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            run_state = _unpack(z["run_state"])
        return dict(step=meta["step"], time_s=meta["time_s"], wall_time_s=float(run_state["t_wall"]))
    except Exception:  # noqa: BLE001 - a status read never fails on a bad checkpoint
        return None


def load(path) -> dict:
    path = Path(path)
    allowed = "a checkpoint.npz written by a run with --checkpoint-every"
    if not path.is_file():
        raise SSFInputError(f"--resume: {str(path)!r} does not exist; allowed: {allowed} (a run "
                            "killed before its first checkpoint cannot be resumed: rerun it with --overwrite)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            paths = json.loads(str(z["field_paths"]))
            fields = {p: z[f"f{k}"] for k, p in enumerate(paths)}
            host = _unpack(z["host"])
            run_state = _unpack(z["run_state"])
    except SSFInputError:
        raise
    except Exception as e:  # truncated, foreign or tampered file
        raise SSFInputError(f"--resume: {str(path)!r} is not a readable checkpoint "
                            f"({type(e).__name__}: {e}); allowed: {allowed}") from None
    if meta.get("format") != FORMAT:
        raise SSFInputError(f"--resume: checkpoint format {meta.get('format')} is not supported; "
                            f"allowed: format {FORMAT}")
    return dict(fields=fields, host=host, run_state=run_state, meta=meta)
