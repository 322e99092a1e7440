"""Command line: `python -m ssf_taichi scene|list|verify|pept|sweep ...` (see --help of each).

Exit status: 0 success, 2 bad input (unknown scene, key or value, unsafe dt), 3 the run became
unphysical (NaN, runaway energy, overlap, grid overflow, particle left the domain; outputs so
far are kept; for `sweep`: one run or more failed, the others finished), 75 stopped at the
--max-hours wall-time limit with a checkpoint (for `sweep`: runs left to the same command), 130
interrupted.
`--version` prints the version; `--verbose` (before or after the subcommand) shows Taichi's
start-up banner, which is otherwise kept out of the output. summary.json's `command` is the
command line as typed, quoted so that it can be pasted back into a shell.
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys

from .errors import RunInterrupted, SSFInputError, SimulationError


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


#: the longest --max-hours (run_scene's max_wall_s allows up to 1e9 s)
MAX_HOURS = 1e9 / 3600.0


def hours_arg(text):
    """argparse type of --max-hours: a number of hours in (0, MAX_HOURS]."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and 0 < v <= MAX_HOURS):
        raise argparse.ArgumentTypeError(f"expected a number of hours in (0, {MAX_HOURS:.6g}], got {text!r}")
    return v


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


EXIT_STATUS = """exit status:
  0    done
  2    bad input (the message names the parameter and what is allowed)
  3    the run became unphysical (outputs so far are kept; summary.json says failed)
  75   stopped at the --max-hours wall-time limit (checkpoint written: continue with --resume DIR)
  130  interrupted (outputs so far are kept)"""

EPILOGS = {
    None: """examples:
  python -m ssf_taichi list
  python -m ssf_taichi scene drum2d --set rpm=5 --rotations 3 --out outputs/drum2d-default
  python -m ssf_taichi sweep drum2d --grid fill=0.2,0.33,0.4 --seeds 3 --rotations 2
""" + EXIT_STATUS,
    "scene": """examples:
  python -m ssf_taichi scene drum2d --set fill=0.4 --set baffles=large --rotations 3
  python -m ssf_taichi scene box --duration 0.05 --vtk-every 500 --frames 0
""" + EXIT_STATUS,
    "list": """example:
  python -m ssf_taichi list
each scene: its parameters (default, unit, allowed range), its default run length and the
estimated run time of that default run on this machine.

exit status:
  0    done""",
    "verify": """example:
  python -m ssf_taichi verify --quick --case darcy

exit status:
  0    every case passed
  1    a case failed (named in the report)
  2    bad input (unknown case)
  130  interrupted""",
    "pept": """example:
  python -m ssf_taichi pept outputs/helix_case1 --tracers 0 5
  python -m ssf_taichi pept outputs/helix_case2 --rotations 0.25 1   # one window of the run

exit status:
  0    done
  2    bad input (no trajectory, or one without velocities)
  130  interrupted""",
    "sweep": """examples:
  python -m ssf_taichi sweep drum2d --grid fill=0.2,0.33,0.4 --grid rpm=1,5 --seeds 2 --rotations 1
  python -m ssf_taichi sweep drum2d --grid baffles=none,large --scheduler tcp://10.0.0.5:8786
each run gets its own folder DIR/runs/<key=value..._seedS>/ with the usual outputs; DIR/sweep.csv
holds one row per run and DIR/plots/ each scalar result against each swept key. Running the
same command again skips finished runs and retries failed ones.

exit status:
  0    every run completed
  2    bad input (checked for every combination before any run starts)
  3    one run or more failed (the others completed; sweep.csv names each error)
  75   the --max-hours limit stopped runs or kept them from starting (the same command goes on)
  130  interrupted (finished runs are kept)""",
    "status": """examples:
  python -m ssf_taichi status outputs/drum2d-default
  python -m ssf_taichi status outputs/validate_drum3d      # every run folder below, with an ETA
reads summary.json and metrics.csv (and, for summaries from before they carried it, the
checkpoint's progress) and writes nothing: safe on runs under way, and on killed ones (they still
say running; their checkpoint's age tells).

exit status:
  0    done
  2    bad input (no run folder there)""",
}


def _finish_parsers(ap: argparse.ArgumentParser, sub) -> None:
    """--version, --verbose, and an epilog with an example and the exit statuses on every parser."""
    from . import __version__
    ap.add_argument("--version", action="version", version=f"ssf_taichi {__version__}")
    ap.add_argument("--verbose", action="store_true", help="show Taichi's start-up banner")
    for p in [ap, *sub.choices.values()]:
        name = None if p is ap else p.prog.split()[-1]
        if name in EPILOGS and not p.epilog:
            p.epilog = EPILOGS[name]
            p.formatter_class = argparse.RawDescriptionHelpFormatter
        if p is not ap:   # also accepted after the subcommand
            p.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS,
                           help="show Taichi's start-up banner")
    sc = sub.choices.get("scene")
    if sc is not None and not any("--vtk-every" in a.option_strings for a in sc._actions):
        sc.add_argument("--vtk-every", type=_positive_int, default=0, metavar="N",
                        help="write ParaView/VTK particle snapshots (vtk/*.vtu + .pvd) every N steps "
                             "(0 = none)")


def _add_sweep_parser(sub) -> None:
    sw = sub.add_parser("sweep", help="run a parameter sweep (cartesian product x seeds) on Dask",
                        description="Run every combination of the --grid values (x --seeds) as independent "
                                    "runs on dask.distributed: a local cluster of processes by default, "
                                    "or a running scheduler (--scheduler).")
    sw.add_argument("name", help="scene name or path to a scene .py file")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="a swept parameter and its values (repeatable; the product is run)")
    sw.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a fixed parameter for every run (repeatable)")
    sw.add_argument("--seeds", type=_positive_int, default=1, help="seeds 0..N-1 per combination (default 1)")
    g = sw.add_mutually_exclusive_group()
    g.add_argument("--rotations", type=_float, help="run length in drum rotations")
    g.add_argument("--duration", type=_float, help="run length in seconds of simulated time")
    sw.add_argument("--out", help="sweep folder (default outputs/sweep-<scene>-<hash of the sweep>, so that "
                                  "the same command finds its earlier runs)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="address of a running dask scheduler "
                                                            "(default: a local cluster)")
    sw.add_argument("--workers", type=_positive_int, help="local worker processes (default: CPU cores)")
    sw.add_argument("--frames", type=_positive_int, default=0, help="frames per run (default 0 = none)")
    sw.add_argument("--precision", choices=("f32", "f64"), default="f64")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--extend", action="store_true",
                    help="continue runs shorter than --rotations/--duration (finished or not) from their "
                         "checkpoints instead of starting them again")
    sw.add_argument("--max-hours", type=hours_arg, metavar="H",
                    help="wall-time limit of the whole sweep (e.g. a batch job's): runs under way stop "
                         "with a checkpoint, runs not started by then are left; the same command goes on")


def _run_sweep(args) -> int:
    from .scene import parse_set_args
    from .sweep import parse_grid, run_sweep
    res = run_sweep(args.name, parse_grid(args.grid), fixed=parse_set_args(args.sets), seeds=args.seeds,
                    rotations=args.rotations, duration_s=args.duration, out_dir=args.out,
                    scheduler=args.scheduler, workers=args.workers, frames=args.frames,
                    precision=args.precision, progress=not args.no_progress, extend=args.extend,
                    max_hours=args.max_hours)
    from .sweep import stopped_by_time
    left = [r for r in res["runs"] if stopped_by_time(r)]
    failed = [r for r in res["runs"] if r["status"] != "completed" and not stopped_by_time(r)]
    print(f"sweep: {len(res['runs']) - len(failed) - len(left)} of {len(res['runs'])} runs completed "
          f"({res['skipped']} finished earlier) -> {res['csv']}")
    for r in failed:
        print(f"  failed: {r['run']}: {r.get('error')}", file=sys.stderr)
    if left:
        print(f"  {len(left)} runs stopped at the --max-hours limit or not started "
              f"({', '.join(r['run'] for r in left)}): the same command goes on with them", file=sys.stderr)
    from .errors import WALL_TIME_EXIT_STATUS
    return 3 if failed else (WALL_TIME_EXIT_STATUS if left else 0)


def _run_length_line(name: str) -> str:
    from .estimate import describe_run
    try:
        return "    " + describe_run(name)
    except Exception as e:  # noqa: BLE001 - a listing must not fail on one scene's estimate
        return f"    default run: (not available: {e})"


def _configure_output(args) -> None:
    if getattr(args, "verbose", False):
        from . import runtime
        runtime.set_verbose(True)
    if args.command == "scene" and getattr(args, "vtk_every", 0):
        from .io import vtk
        vtk.request(every_steps=args.vtk_every)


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
    sc.add_argument("--seed", type=_positive_int, default=0, help="random seed for the initial packing")
    sc.add_argument("--threads", type=_positive_int, default=None, metavar="N",
                    help="CPU threads (default: every core); give each run 1 when several share the cores")
    sc.add_argument("--dt", type=_float, help="DEM time step in s (default: derived from the contact "
                                               "time and friction limits; refused above the stability limit)")
    sc.add_argument("--unsafe", action="store_true", help="accept a --dt above the stability limit")
    sc.add_argument("--no-progress", action="store_true", help="no progress bar")
    og = sc.add_mutually_exclusive_group()
    og.add_argument("--overwrite", action="store_true",
                    help="replace the run held in the --out folder, once the new run is ready to start "
                         "(an --out holding a run is refused otherwise)")
    og.add_argument("--resume", metavar="DIR",
                    help="continue the run in DIR from its last checkpoint, with its own settings")
    sc.add_argument("--extend", action="store_true",
                    help="with --resume DIR and --rotations/--duration: continue the run, finished or "
                         "not, to this longer total length, at its own metrics and frame cadence")
    sc.add_argument("--checkpoint-every", type=_float, default=None, metavar="SECONDS",
                    help="write checkpoint.npz (the complete state) every SECONDS of wall time and at "
                         "the end (default 300, or the resumed run's; 0 = never)")
    sc.add_argument("--max-hours", type=hours_arg, metavar="H",
                    help="wall-time limit counted from the start (setup and compilation included; give "
                         "a batch job's limit less a few minutes for the plots and movie that follow): "
                         "the run stops at the first launch of steps (at most 200) that ends after H "
                         "hours, with a checkpoint and exit status 75; --resume DIR goes on")
    sub.add_parser("list", help="list scenes with their parameters, defaults and units")
    vf = sub.add_parser("verify", help="write the work-precision (error vs run time) report")
    vf.add_argument("--quick", action="store_true", help="a short sweep (a couple of minutes)")
    vf.add_argument("--out", help="output folder (default outputs/verify-<timestamp>)")
    vf.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu")
    vf.add_argument("--case", action="append", metavar="NAME",
                    help="run only this case (repeatable), e.g. --case darcy --case twophase")
    pp = sub.add_parser("pept", help="rerun the PEPT-style flow analysis on a stored mixer trajectory",
                        description="PEPT-style analysis (speed histograms, radial velocity map, occupancy, "
                                    "tracer traces) of RUN_DIR/trajectory.h5 (or the trajectory.npz of an older run), "
                                    "read block by block, without the DEM. Example: "
                                    "python -m ssf_taichi pept outputs/helix_case1 --tracers 0 5")
    pp.add_argument("run_dir", help="a helix_mixer run folder holding trajectory.h5 / trajectory.npz (or the file itself)")
    pp.add_argument("--out", help="output folder (default: the run folder)")
    pp.add_argument("--tracers", type=int, nargs="*", help="grain indices to trace (default: the run's)")
    pp.add_argument("--rotations", type=float, nargs=2, metavar=("FROM", "TO"),
                    help="only the frames between these blade rotations (e.g. 0.25 1 to compare runs at "
                         "different rpm over the same rotations); default output folder then "
                         "RUN_DIR/pept_rotations_FROM-TO")
    pp.add_argument("--top", type=_float, help="top-region thickness in mm (default: the run's)")
    st = sub.add_parser("status", help="where runs stand: simulated time or rotations reached, DEM time, "
                                       "rate and ETA, checkpoint age",
                        description="Reads the summary.json (and metrics.csv) of a run folder, of a sweep "
                                    "folder's runs, or of every run folder up to three levels below each PATH.")
    st.add_argument("paths", nargs="+", metavar="PATH", help="run folder, sweep folder, or a folder of them")
    st.add_argument("--json", action="store_true", help="print the rows as JSON")
    _add_sweep_parser(sub)
    _finish_parsers(ap, sub)
    return ap


def main(argv=None) -> int:
    """Entry point (`python -m ssf_taichi`, `ssf-taichi`); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    saved = sys.argv
    # the run driver records " ".join(sys.argv) as summary.json's `command`: make it re-runnable
    sys.argv = ["python", "-m", "ssf_taichi", *(shlex.quote(a) for a in argv)]
    try:
        return _main(argv)
    finally:
        sys.argv = saved
        if "ssf_taichi.io.vtk" in sys.modules:   # --vtk-every applies to this command only
            sys.modules["ssf_taichi.io.vtk"].request(0)


def _main(argv) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    _configure_output(args)
    try:
        if args.command == "sweep":
            return _run_sweep(args)
        if args.command == "list":
            from .scene import available_scenes, describe, load_scene
            for name in sorted(available_scenes()):
                print(describe(load_scene(name)))
                print(_run_length_line(name))
                print()
            return 0
        if args.command == "scene":
            from .run import run_scene
            from .scene import parse_set_args
            out = args.out
            if args.resume:
                from pathlib import Path
                if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
                    raise SSFInputError(f"--out = {args.out!r} differs from --resume = {args.resume!r}; "
                                        "allowed: --resume DIR alone (the run continues in DIR)")
                out = args.resume
            run_scene(args.name, parse_set_args(args.sets), rotations=args.rotations,
                      duration_s=args.duration, out_dir=out, frames=args.frames,
                      movie=args.movie, live=args.live, arch=args.arch, precision=args.precision,
                      seed=args.seed, dt=args.dt, unsafe=args.unsafe, progress=not args.no_progress,
                      overwrite=args.overwrite, resume=bool(args.resume), extend=args.extend,
                      checkpoint_every_s=args.checkpoint_every, threads=args.threads,
                      max_wall_s=None if args.max_hours is None else 3600.0 * args.max_hours)
            return 0
        if args.command == "pept":
            from pathlib import Path
            from .io.pept_plots import pept_report
            from .trajectory import Trajectory
            src = Path(args.run_dir)
            f = src if src.is_file() else next((src / n for n in ("trajectory.h5", "trajectory.npz")
                                                if (src / n).is_file()), src / "trajectory.h5")
            tr = Trajectory.load(f)
            out = args.out or (f.parent if args.rotations is None else
                               f.parent / f"pept_rotations_{args.rotations[0]:g}-{args.rotations[1]:g}")
            res = pept_report(tr, out, tracers=args.tracers,
                              top_thickness_m=None if args.top is None else args.top * 1e-3,
                              rotations=args.rotations)
            def g(v):
                return "-" if v is None else f"{v:.3g}"
            print(f"mean speed {g(res['mean_speed_mm_s'])} mm/s (top region {g(res['mean_speed_top_mm_s'])}, "
                  f"interior {g(res['mean_speed_interior_mm_s'])}); from displacements between frames "
                  f"{g(res.get('mean_displacement_speed_mm_s'))} mm/s (top {g(res.get('mean_displacement_speed_top_mm_s'))}, "
                  f"interior {g(res.get('mean_displacement_speed_interior_mm_s'))}); "
                  f"tracer z period {g(res['tracer_z_period_s'])} s (below 4 blade periods: "
                  f"{g(res.get('tracer_z_fast_period_s'))} s), blade period {g(res['blade_period_s'])} s -> "
                  f"{Path(out) / 'pept.json'}")
            return 0
        if args.command == "status":
            from .status import folder_status, format_rows
            rows = {p: folder_status(p) for p in args.paths}
            if args.json:
                import json
                print(json.dumps([r for v in rows.values() for r in v], indent=1))
            else:
                print("\n".join(format_rows(v, p) for p, v in rows.items()))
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
    except RunInterrupted as e:
        print(f"{e}; outputs so far are kept (summary.json: interrupted)", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print("interrupted; outputs so far are kept", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    sys.exit(main())
