"""Taichi initialisation: backend choice and floating-point precision.

Contract: `init()` must be called before any field is created (no field exists at import time
anywhere in the package). `real()` returns the Taichi float type chosen for DEM state.
`arch="auto"` picks CUDA only when an NVIDIA device node exists, and otherwise the CPU: on
machines without a GPU, `ti.gpu` can crash inside Taichi's OpenGL probe, so it is never asked for.
Taichi's start-up banner (`[Taichi] version ...` at import, `[Taichi] Starting on arch=...` in
`ti.init`) is kept out of the output unless `set_verbose(True)` (the CLI's --verbose) or the
environment variable ENABLE_TAICHI_HEADER_PRINT=1 asks for it.
With SSF_SHORT_SOURCE_INFO=1 in the environment (the test suite sets it) `init()` makes Taichi's
compiler keep a one-line source reference per statement instead of a wrapped excerpt with a
caret line (`short_source_info`): the same kernels, half the time of Taichi's AST
transformation (a cold run of the suite: 11 % less time, most of a cold compile being LLVM's).
"""
from __future__ import annotations

import os
import shutil

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")   # read by taichi at import

ARCHES = ("auto", "cpu", "cuda", "vulkan")
PRECISIONS = ("f32", "f64")
DEFAULT_PRECISION = "f64"  # f32 halves memory traffic but loses tiny overlaps and heat increments

_state = {"arch": None, "precision": None, "threads": None}
_verbose = {"on": os.environ.get("ENABLE_TAICHI_HEADER_PRINT", "0").lower() not in ("0", "false", "f")}


def set_verbose(on: bool = True) -> None:
    """Show Taichi's start-up lines (version banner now, arch line at each init) or hide them."""
    was_on, _verbose["on"] = _verbose["on"], bool(on)
    if on and not was_on:
        try:
            from taichi._lib.utils import _print_taichi_header  # private; the banner itself
            _print_taichi_header()
        except Exception:  # noqa: BLE001 - a banner is not worth failing for
            import taichi as ti
            print(f"[Taichi] version {'.'.join(map(str, ti.__version__))}")


def _has_nvidia() -> bool:
    return os.path.exists("/dev/nvidia0") or (shutil.which("nvidia-smi") is not None
                                               and os.path.exists("/proc/driver/nvidia"))


def short_source_info() -> bool:
    """Make Taichi's AST transformer record, for each statement and expression it compiles, only
    `File "...", line N, in f:` and that source line (for compile-error messages and the IR's
    debug info) instead of the source excerpt wrapped to 80 columns with a caret line under the
    expression. Taichi builds that excerpt eagerly for every node of every kernel and ti.func it
    compiles, whether or not an error ever needs it: measured on a small 3D bed's Simulation
    (32 kernels, offline cache warm), its AST transformation took 2.27 s, 1.08 s with this, and
    the whole build-and-600-steps 4.07 s against 2.80 s. The generated code is the same.
    Returns False (and changes nothing) where this Taichi lacks the private method."""
    try:
        from taichi.lang.ast import ast_transformer_utils as atu
        ctx_cls = atu.ASTTransformerContext
        ctx_cls.get_pos_info   # noqa: B018 - the method this replaces must exist
    except (ImportError, AttributeError):
        return False

    def get_pos_info(self, node):
        return (f'File "{self.file}", line {node.lineno + self.lineno_offset}, '
                f'in {self.func.func.__name__}:\n{self.src[node.lineno - 1]}\n')

    ctx_cls.get_pos_info = get_pos_info
    return True


def resolve_arch(arch: str) -> str:
    """Map a user arch name to a concrete backend name ('cpu', 'cuda', 'vulkan')."""
    from .errors import SSFInputError
    if arch not in ARCHES:
        raise SSFInputError(f"arch must be one of {', '.join(ARCHES)}; got {arch!r}")
    if arch == "auto":
        return "cuda" if _has_nvidia() else "cpu"
    return arch


def init(arch: str = "cpu", precision: str = DEFAULT_PRECISION, seed: int = 0,
         debug: bool = False, cpu_threads: int | None = None) -> str:
    """(Re-)initialise Taichi. Returns the concrete arch used.

    All previously created fields become invalid; callers must rebuild simulations afterwards.
    """
    import taichi as ti
    from .errors import SSFInputError
    if precision not in PRECISIONS:
        raise SSFInputError(f"precision must be one of {', '.join(PRECISIONS)}; got {precision!r}")
    concrete = resolve_arch(arch)
    if os.environ.get("SSF_SHORT_SOURCE_INFO", "0") == "1":
        short_source_info()
    ti_arch = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[concrete]
    fp = ti.f64 if precision == "f64" else ti.f32
    kwargs = dict(arch=ti_arch, default_fp=fp, default_ip=ti.i32, random_seed=int(seed),
                  debug=debug, log_level=ti.WARN, offline_cache=True)
    if concrete == "cpu" and cpu_threads:
        kwargs["cpu_max_num_threads"] = int(cpu_threads)
    if _verbose["on"]:
        ti.init(**kwargs)
    else:   # `[Taichi] Starting on arch=...` is a plain print in ti.init
        import contextlib
        import io
        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(**kwargs)
    if concrete != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        raise SSFInputError(f"arch {concrete!r} is not available on this machine; use --arch cpu")
    # the thread pool Taichi actually made: the argument, else TI_CPU_MAX_NUM_THREADS (the sweep's
    # workers run one thread each), else all cores
    threads = int(ti.lang.impl.current_cfg().cpu_max_num_threads) if concrete == "cpu" else None
    _state.update(arch=concrete, precision=precision, threads=threads or (os.cpu_count() or 1))
    return concrete


def real():
    """Taichi float type for DEM state (per `init(precision=...)`)."""
    import taichi as ti
    if _state["precision"] is None:
        raise RuntimeError("ssf_taichi.runtime.init() must be called before building a simulation")
    return ti.f64 if _state["precision"] == "f64" else ti.f32


def current() -> dict:
    return dict(_state)


def f32_frozen_speed(distance: float, dt: float) -> float:
    """Speed (m/s) below which a float32 coordinate of magnitude `distance` (m) does not change in
    a step dt (s): u / (2 dt), u = ulp(distance) (verify case 'precision')."""
    import numpy as np
    return float(np.spacing(np.float32(abs(distance)))) / (2 * dt)


def f32_motion_warning(lo, hi, dt: float) -> str | None:
    """The float32 warning of a run (None in float64): coordinates at the far edge of the grid box
    lo..hi (m) are multiples of u = ulp(|x|), so a grain there slower than u / (2 dt) (m/s; dt in
    s) along an axis does not move along it in a step, and a faster one moves up to u / (2 v dt)
    wrong: 5 % at 20 times that speed (verify case 'precision')."""
    if _state["precision"] != "f32":
        return None
    import numpy as np
    edge = float(np.max(np.abs(np.concatenate([np.asarray(lo, float), np.asarray(hi, float)]))))
    v0 = f32_frozen_speed(edge, dt)
    return (f"precision f32: near |x| = {edge:.3g} m (the grid box's edge) a grain slower than "
            f"{v0 * 1e3:.3g} mm/s does not move in a step of {dt:.3g} s, and below {20 * v0 * 1e3:.3g} mm/s "
            "its speed can be off by 5 % or more (positions round to ulp(|x|)); slow beds (a drum at "
            "0.5 rpm) need --precision f64, the default")
