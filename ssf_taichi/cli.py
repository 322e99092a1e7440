"""Command line: `python -m ssf_taichi scene|list|verify ...` (see --help of each).

Exit status: 0 success, 2 bad input (unknown scene, key or value, unsafe dt), 3 the run became
unphysical (NaN, runaway energy, overlap, grid overflow, particle left the domain; outputs so
far are kept), 130 interrupted.
"""
from __future__ import annotations

import argparse
import sys

from .errors import SSFInputError, SimulationError


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m ssf_taichi",
                                 description="Discrete-particle simulator for mixed solid-state fermentation.")
    sub = ap.add_subparsers(dest="command", required=True)
    sc = sub.add_parser("scene", help="run a scene (name from `list`, or a path to a scene .py)",
                        description="Run a scene headless (frames, movie, metrics, plots, summary).")
    sc.add_argument("name", help="scene name or path to a scene file")
    sc.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scene parameter (repeatable); `list` shows them with units")
    g = sc.add_mutually_exclusive_group()
    g.add_argument("--rotations", type=_float, help="run length in drum rotations")
    g.add_argument("--duration", type=_float, help="run length in seconds of simulated time")
    sc.add_argument("--out", help="output folder (default outputs/<scene>-<timestamp>)")
    sc.add_argument("--frames", type=_positive_int, help="number of frames to write (default 60; 0 = none)")
    sc.add_argument("--movie", choices=("mp4", "gif", "none"), default="mp4")
    sc.add_argument("--live", action="store_true", help="open a live window if a display exists")
    sc.add_argument("--arch", choices=("auto", "cpu", "cuda", "vulkan"), default="cpu",
                    help="Taichi backend (auto picks cuda only when an NVIDIA device exists)")
    sc.add_argument("--precision", choices=("f32", "f64"), default="f64",
                    help="floating point for DEM state (default f64)")
    sc.add_argument("--seed", type=int, default=0, help="random seed for the initial packing")
    sc.add_argument("--dt", type=_float, help="DEM time step in s (default: derived from the contact "
                                               "time and friction limits; refused above the stability limit)")
    sc.add_argument("--unsafe", action="store_true", help="accept a --dt above the stability limit")
    sc.add_argument("--no-progress", action="store_true", help="no progress bar")
    sub.add_parser("list", help="list scenes with their parameters, defaults and units")
    vf = sub.add_parser("verify", help="write the work-precision (error vs run time) report")
    vf.add_argument("--quick", action="store_true", help="a short sweep (a couple of minutes)")
    vf.add_argument("--out", help="output folder (default outputs/verify-<timestamp>)")
    vf.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu")
    vf.add_argument("--case", action="append", metavar="NAME",
                    help="run only this case (repeatable), e.g. --case darcy --case twophase")
    pp = sub.add_parser("pept", help="rerun the PEPT-style flow analysis on a stored mixer trajectory",
                        description="PEPT-style analysis (speed histograms, radial velocity map, occupancy, "
                                    "tracer traces) of RUN_DIR/trajectory.npz, without the DEM. Example: "
                                    "python -m ssf_taichi pept outputs/helix_case1 --tracers 0 5")
    pp.add_argument("run_dir", help="a helix_mixer run folder holding trajectory.npz (or the .npz file)")
    pp.add_argument("--out", help="output folder (default: the run folder)")
    pp.add_argument("--tracers", type=int, nargs="*", help="grain indices to trace (default: the run's)")
    pp.add_argument("--top", type=_float, help="top-region thickness in mm (default: the run's)")
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        if args.command == "list":
            from .scene import available_scenes, describe, load_scene
            for name in sorted(available_scenes()):
                print(describe(load_scene(name)))
                print()
            return 0
        if args.command == "scene":
            from .run import run_scene
            from .scene import parse_set_args
            run_scene(args.name, parse_set_args(args.sets), rotations=args.rotations,
                      duration_s=args.duration, out_dir=args.out, frames=args.frames,
                      movie=args.movie, live=args.live, arch=args.arch, precision=args.precision,
                      seed=args.seed, dt=args.dt, unsafe=args.unsafe, progress=not args.no_progress)
            return 0
        if args.command == "pept":
            from pathlib import Path
            from .io.pept_plots import pept_report
            from .trajectory import Trajectory
            src = Path(args.run_dir)
            f = src if src.suffix == ".npz" else src / "trajectory.npz"
            tr = Trajectory.load(f)
            res = pept_report(tr, args.out or f.parent, tracers=args.tracers,
                              top_thickness_m=None if args.top is None else args.top * 1e-3)
            print(f"mean speed {res['mean_speed_mm_s']:.3g} mm/s (top region {res['mean_speed_top_mm_s']} mm/s); "
                  f"tracer z period {res['tracer_z_period_s']} s, blade period {res['blade_period_s']} s -> "
                  f"{Path(args.out or f.parent) / 'pept.json'}")
            return 0
        if args.command == "verify":
            from .verify import run_verify
            rep = run_verify(quick=args.quick, out_dir=args.out, arch=args.arch, cases=args.case)
            failed = [n for n, c in rep["cases"].items() if c.get("status") == "failed"]
            return 1 if failed else 0   # a failed case is a failed verification
    except SSFInputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except SimulationError as e:
        print(f"run stopped: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("interrupted; outputs so far are kept", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    sys.exit(main())
