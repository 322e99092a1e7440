"""Scene files: documented, overridable parameters and the set-up they build.

Contract: a scene is a module of the `scenes` package (built in: `import scenes.drum2d`) or a
Python file anywhere (a user's own scene, given by its path), defining
  NAME: str, DESCRIPTION: str, PARAMS: list[Param],
  DEFAULT_RUN: dict with 'rotations' or 'duration_s' (or a function of p returning one),
  build(p: dict, ctx: Context) -> Setup
`p` holds every parameter (defaults overridden by `--set KEY=VALUE`), parsed and range-checked;
an unknown key or bad value raises SSFInputError naming the key and what is allowed. `build`
returns a `Setup` whose Model is ready to run (settled, coloured). The package never imports
scenes at import time: `load_scene(name)` imports the built-in scene `scenes.<name>` by module
name, or loads a `.py` file by path; directories named in the environment variable SSF_SCENES
(os.pathsep-separated) add scene files found by name, and take precedence over built-ins.
"""
from __future__ import annotations

import importlib
import importlib.util
import math
import numbers
import os
import pkgutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .errors import SSFInputError


@dataclass(frozen=True)
class Param:
    """One scene parameter. `unit` is shown to the user ('m', 'rpm', '-', ...); values are
    given in that unit and the scene converts to SI. `choices` or `lo`/`hi` bound the value."""
    name: str
    default: Any
    unit: str
    help: str
    choices: tuple | None = None
    lo: float | None = None
    hi: float | None = None

    def allowed(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(str(c) for c in self.choices)
        if self.lo is not None or self.hi is not None:
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            return f"a number in [{lo}, {hi}] {self.unit}".rstrip()
        if isinstance(self.default, bool):
            return "true or false"
        if self.default is None or isinstance(self.default, str):
            return "a string"
        return f"a {type(self.default).__name__}"

    def parse(self, value):
        """Text (from --set) or a typed value (Python API) -> the value in the default's type,
        checked: finite, in range, one of the choices; SSFInputError naming the parameter."""
        if isinstance(value, str):
            value = self._from_text(value)
        value = self._typed(value)
        if self.choices is not None and value not in self.choices:
            raise SSFInputError(f"scene parameter {self.name} = {value!r} is not allowed; "
                                f"allowed: {self.allowed()}")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise SSFInputError(f"scene parameter {self.name} = {value} is not a finite number; "
                                    f"allowed: {self.allowed()}")
            if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
                raise SSFInputError(f"scene parameter {self.name} = {value} {self.unit} is out of "
                                    f"range; allowed: {self.allowed()}")
        return value

    def _typed(self, value):
        """The value converted to the default's kind (bool, int, float, text); refused if it is
        of another kind (a float 2.5 for an integer, a number for a file name, ...)."""
        d = self.default
        bad = SSFInputError(f"scene parameter {self.name} = {value!r} is not valid; "
                            f"allowed: {self.allowed()}")
        if self.choices is not None and value in self.choices:
            return value
        if isinstance(d, bool):
            if isinstance(value, bool) or type(value).__name__ == "bool_":
                return bool(value)
            raise bad
        if isinstance(d, (int, float)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise bad
            if isinstance(d, int):
                if isinstance(value, numbers.Integral):
                    return int(value)
                f = float(value)
                if math.isfinite(f) and f == int(f):
                    return int(f)
                if not math.isfinite(f):
                    return f          # refused below as not finite
                raise bad
            return float(value)
        if value is None or isinstance(value, str):
            return value
        if isinstance(value, os.PathLike):
            return os.fspath(value)
        if self.choices is not None:
            return value              # refused by the choices check
        raise bad

    def _from_text(self, text: str):
        d = self.default
        try:
            if isinstance(d, bool):
                low = text.strip().lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            if isinstance(d, int):
                try:
                    return int(text)
                except ValueError:
                    return float(text)   # 1e3 is taken, 2.5 and nan are refused by _typed
            if isinstance(d, float):
                return float(text)
            if self.choices is not None and all(isinstance(c, (int, float)) for c in self.choices):
                return type(self.choices[0])(text)
        except ValueError:
            raise SSFInputError(f"scene parameter {self.name} = {text!r} is not valid; "
                                f"allowed: {self.allowed()}") from None
        if self.choices is not None and text in self.choices:
            return text           # a choice named 'none' is the text, not None
        if text.lower() in ("none", "null", ""):
            return None
        return text


@dataclass
class Context:
    """Run-wide settings a scene may use: seed, backend, precision, user dt, cache folder."""
    seed: int = 0
    arch: str = "cpu"
    precision: str = "f64"
    dt: float | None = None
    unsafe: bool = False
    cache_dir: Path | None = None
    progress: bool = True
    log: Callable[[str], None] = print


@dataclass
class Setup:
    """What a scene hands to the run driver.

    model: ready-to-run Model. omega: drum angular speed (rad/s) or None (rotations then
    unavailable). view: renderer View. analysis: dict naming the analyses that apply, e.g.
    {'entropy': {'cell_size': 0.02, 'slices': None}, 'axial': {'length': 0.2, ...}}.
    results: scene-level results known before running (top-area/volume ratio, Froude).
    parameters_si: the parameters in SI with units, for summary.json.
    color: 'tag', (module, field, vmin, vmax) for scalar colouring, or (module, field, palette)
    for a categorical field (integer classes indexing the (K, 3) RGB palette).
    lines: optional sim -> (M, 2, dim) array of segments (m) drawn over the grains (e.g. bonds).
    tag_names: optional {tag: legend text} for color 'tag' (default 'tag N').
    """
    model: Any
    view: Any
    omega: float | None = None
    analysis: dict = field(default_factory=dict)
    results: dict = field(default_factory=dict)
    parameters_si: dict = field(default_factory=dict)
    color: Any = "tag"
    sim_kwargs: dict = field(default_factory=dict)
    probes: dict = field(default_factory=dict)
    #: optional (N, dim) -> (N, dim) map applied to positions before rendering (e.g. a 3D top
    #: view), and the wall outlines to draw with it (None: the walls' own drawables)
    project: Callable | None = None
    overlay: list | None = None
    draw_geometry: bool = True
    lines: Callable | None = None
    tag_names: dict | None = None
    #: optional Simulation class/factory (same arguments as Simulation), e.g.
    #: trajectory.FrozenSimulation for a static bed or ReplaySimulation for post-processing
    simulation: Callable | None = None


#: the package holding the built-in scenes (top-level `scenes/` of the repository)
BUILTIN_PACKAGE = "scenes"


def scene_dirs() -> list[Path]:
    """Directories of user scene files named in SSF_SCENES (os.pathsep-separated), existing only."""
    raw = os.environ.get("SSF_SCENES", "")
    out = []
    for part in raw.split(os.pathsep):
        d = Path(part) if part else None
        if d is not None and d.is_dir() and d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out


def builtin_scenes() -> list[str]:
    """Names of the modules of the built-in `scenes` package (empty if it is not importable)."""
    try:
        pkg = importlib.import_module(BUILTIN_PACKAGE)
    except ModuleNotFoundError as e:
        if e.name != BUILTIN_PACKAGE:
            raise
        return []
    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__)
                  if not m.ispkg and not m.name.startswith("_"))


def available_scenes() -> dict[str, str]:
    """Scene name -> where it is loaded from: a scene file path (SSF_SCENES directories, which
    take precedence) or the module name `scenes.<name>` of a built-in scene."""
    found: dict[str, str] = {}
    for d in scene_dirs():
        for f in sorted(d.glob("*.py")):
            if not f.name.startswith("_"):
                found.setdefault(f.stem, str(f))
    for name in builtin_scenes():
        found.setdefault(name, f"{BUILTIN_PACKAGE}.{name}")
    return found


def _load_file(path: Path):
    spec = importlib.util.spec_from_file_location(f"ssf_scene_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def load_scene(name_or_path: str):
    """The scene module for a name from `available_scenes()` or a path to a `.py` scene file."""
    p = Path(name_or_path)
    if p.suffix == ".py":
        if not p.is_file():
            raise SSFInputError(f"scene file {name_or_path!r} does not exist; give an existing .py "
                                f"file or one of: {', '.join(sorted(available_scenes())) or '(none found)'}")
        mod, where = _load_file(p), p
    else:
        scenes = available_scenes()
        if name_or_path not in scenes:
            raise SSFInputError(f"unknown scene {name_or_path!r}; available: "
                                f"{', '.join(sorted(scenes)) or '(none found)'} (or a path to a .py file)")
        src = scenes[name_or_path]
        if src.endswith(".py"):
            mod, where = _load_file(Path(src)), Path(src)
        else:
            mod = importlib.import_module(src)
            where = Path(mod.__file__)
    for attr in ("PARAMS", "build"):
        if not hasattr(mod, attr):
            raise SSFInputError(f"scene file {where} lacks {attr}")
    mod.NAME = getattr(mod, "NAME", where.stem)
    mod.PATH = where
    return mod


#: scene parameters that name input files, by parameter name: kind and allowed suffixes
FILE_PARAMS = {
    "init_file": ("particles", (".csv", ".txt", ".npz")),
    "particles": ("particles", (".csv", ".txt", ".npz")),
    "trajectory": ("trajectory", (".npz", ".h5", ".hdf5")),
    "wall_csv": ("table", (".csv", ".txt")),
    "fit_csv": ("table", (".csv", ".txt")),
}


def check_input_files(scene, p: dict):
    """Input files named by parameters (FILE_PARAMS, or Param names of a user scene that end
    in `_file`): they must exist and be readable files of a supported type; particle files and
    trajectories are read and checked in full (cheap, numpy only). Run before anything is built."""
    from . import validate
    for prm in scene.PARAMS:
        value = p.get(prm.name)
        if not isinstance(value, str) or not value.strip():
            continue
        kind, suffixes = FILE_PARAMS.get(prm.name, (None, None))
        if kind is None and not prm.name.endswith("_file"):
            continue
        path = validate.input_file(f"scene parameter {prm.name}", value, suffixes)
        if kind == "particles":
            from .fill import load_particle_file
            load_particle_file(path, None, what=f"scene parameter {prm.name}")
        elif kind == "trajectory":
            validate.check_trajectory_file(path, what=f"scene parameter {prm.name}")


def resolve_params(scene, overrides: dict[str, Any]) -> dict:
    """Defaults overridden by `overrides` (text or typed); unknown keys are an error."""
    params = {p.name: p for p in scene.PARAMS}
    if overrides is None:
        overrides = {}
    if not hasattr(overrides, "items") or not all(isinstance(k, str) for k in overrides):
        raise SSFInputError(f"scene overrides = {overrides!r} is not allowed; allowed: a dict of "
                            "parameter name -> value")
    unknown = [k for k in overrides if k not in params]
    if unknown:
        raise SSFInputError(f"unknown parameter(s) {', '.join(unknown)} for scene {scene.NAME!r}; "
                            f"allowed: {', '.join(params)}")
    out = {}
    for name, prm in params.items():
        out[name] = prm.parse(overrides[name]) if name in overrides else prm.default
    check = getattr(scene, "check_params", None)
    if check:
        check(out)
    check_input_files(scene, out)
    return out


def parse_set_args(items: list[str]) -> dict[str, str]:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise SSFInputError(f"--set expects KEY=VALUE; got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def describe(scene) -> str:
    lines = [f"{scene.NAME}: {getattr(scene, 'DESCRIPTION', '').strip()}"]
    for p in scene.PARAMS:
        lines.append(f"    {p.name:<18} default {p.default!r:<10} [{p.unit}]  {p.help}  ({p.allowed()})")
    return "\n".join(lines)
