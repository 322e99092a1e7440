"""Which way, and how fast, do drum3d's curved baffles carry the bed along the axis? Not a test.

A small curved-baffle drum (default D 0.15 m, L 0.1 m: the thesis drum at half size, 3000
grains, 6 rpm) turned for --rotations from the settled bed, for each inclination (gravity
tilted towards -y, the lower end), helix twist (`baffle_twist`, turns over the length) and
sense of rotation (+rpm carries the bed towards +y, the upper end); `--rest` adds the same
time with the drum at rest (the creep of the inclined bed without mixing). Printed per run:
the axial displacement of the grains' mean position from the settled bed (mm; > 0: uphill),
the grains in five axial slices from the lower end at the end, and the wall time. The thesis
inclines its drum 20 degrees so that the baffles' transport "to the higher right side" leaves
the bed about evenly spread (README chapter 3).

    python benchmarks/drum3d_curved_transport.py                       # 0 and 20 deg, +-6 rpm
    python benchmarks/drum3d_curved_transport.py --inclines 20 --twists 0.25 0.5 1 --senses + --rest
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def _settled_y(over, seed):
    """Axial positions (m) of the settled bed a run starts from (the run left it in the settle cache)."""
    import numpy as np

    from ssf_taichi.scene import Context, load_scene, resolve_params
    scene = load_scene("drum3d")
    model = scene.build(resolve_params(scene, over), Context(seed=seed, log=lambda s: None)).model
    return np.asarray(model.x)[:, 1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inclines", type=float, nargs="+", default=[0.0, 20.0], help="degrees")
    ap.add_argument("--twists", type=float, nargs="+", default=[0.25], help="turns over the drum length")
    ap.add_argument("--senses", nargs="+", default=["+", "-"], choices=["+", "-"], help="signs of rpm")
    ap.add_argument("--rest", action="store_true", help="also the same time at rest")
    ap.add_argument("--rpm", type=float, default=6.0)
    ap.add_argument("--rotations", type=float, default=0.5)
    ap.add_argument("--diameter", type=float, default=0.15)
    ap.add_argument("--length", type=float, default=0.1)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="further drum3d parameters")
    ap.add_argument("--out", default=None, help="keep the run folders here, a new folder (metrics.csv: "
                    "the bed's axial centre over time, column axial_centre_m); default: a temporary folder")
    a = ap.parse_args(argv)
    import numpy as np

    from ssf_taichi import checkpoint
    from ssf_taichi.run import run_scene
    from ssf_taichi.scene import parse_set_args
    L = a.length
    duration = a.rotations * 60.0 / a.rpm
    extra = parse_set_args(a.set)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = a.out or tmp
        for inc in a.inclines:
            for tw in a.twists:
                rpms = [float(f"{s}1") * a.rpm for s in a.senses] + ([0.0] if a.rest else [])
                for rpm in rpms:
                    over = {"baffles": "curved", "diameter": a.diameter, "length": L, "n_particles": a.n,
                            "incline_deg": inc, "rpm": rpm, "settle_time": 0.4, "baffle_twist": tw, **extra}
                    out = Path(tmp) / f"inc{inc:g}_tw{tw:g}_rpm{rpm:g}"
                    t0 = time.perf_counter()
                    run_scene("drum3d", over, duration_s=duration, out_dir=out, frames=0, movie="none",
                              progress=False, threads=1, seed=a.seed, log=lambda s: None)
                    wall = time.perf_counter() - t0
                    st = checkpoint.load(out / checkpoint.FILE_NAME)["fields"]
                    g = np.asarray(st["s.tag"]) >= 0
                    y = np.asarray(st["s.x"])[g][:, 1]
                    y0 = _settled_y(over, a.seed)
                    slices = np.histogram(y, 5, (-L / 2, L / 2))[0].tolist()
                    print(f"incline {inc:>4g} deg, twist {tw:>4g} turns, rpm {rpm:>+5g}, {duration:g} s: "
                          f"mean axial displacement {(y.mean() - y0.mean()) * 1e3:+6.1f} mm (settled bed "
                          f"{y0.mean() * 1e3:+5.1f} mm); grains per slice from the lower end {slices}; "
                          f"{wall:.0f} s wall", flush=True)


if __name__ == "__main__":
    main()
