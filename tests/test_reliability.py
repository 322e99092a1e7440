"""Runs that survive bad input, signals and crashes.

- A table of bad inputs through the command line (in-process `cli.main`, fast; most are refused
  before Taichi is initialised) and through the Python API (`run_scene`): every refusal exits 2
  (raises SSFInputError) with one line naming the input and what is allowed, never a traceback;
  a few go through `python -m ssf_taichi` to check stderr as a user sees it.
- Input files: malformed particle files (ragged rows, another delimiter, NaN radius, tags that
  are not the colours 0/1, no header, partial velocities, garbage .npz) and trajectories.
- Output folders: an existing file, a path below a file, a folder holding a previous run
  (unless --overwrite, which replaces it only once the new run is ready to start, or --resume)
  are refused before anything is built; a folder holding no run is used and its files kept.
- Memory: a bed or a grid that would not fit (SSF_MEMORY_AVAILABLE stands for the machine) is
  refused naming n_particles or the container size, before any lattice or field is made.
- Signals and resume, with real child processes of a small drum2d run (60 grains, baffles, 30
  rpm, a checkpoint at every metrics sample): SIGKILL at a random moment (2-40 % of the run),
  summary.json valid JSON throughout; resume, SIGTERM at a random moment later (exit 143,
  status interrupted, movie and plots from what exists); resume again to the end. metrics.csv
  and the final state (positions, velocities) equal those of an uninterrupted run bit for bit:
  the serial CPU kernel repeats exactly with the same seed, and a checkpoint holds every field
  (neighbour list included) and the step count, so the resumed run takes the same steps.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ssf_taichi.cli import main
from ssf_taichi.errors import SSFInputError

pytestmark = pytest.mark.usefixtures("ti_cpu")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def isolated(ssf_cache, tmp_path, monkeypatch):
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _cli(capsys, argv):
    try:
        code = main(list(argv))
    except SystemExit as e:   # argparse usage errors
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def _write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


# ------------------------------------------------------------------ command line, in-process

BAD_CLI = [
    (["--set", "fill=nan"], "fill = nan is not a finite number"),
    (["--set", "fill=inf"], "fill = inf"),
    (["--set", "fill=-inf"], "fill = -inf"),
    (["--set", "rpm=fast"], "rpm = 'fast' is not valid"),
    (["--set", "n_particles=12.5"], "n_particles = 12.5 is not valid"),
    (["--set", "n_particles=nan"], "n_particles = nan is not a finite number"),
    (["--set", "n_particles=-5"], "n_particles = -5 - is out of range"),
    (["--set", "rotation=maybe"], "rotation = 'maybe' is not valid; allowed: true or false"),
    (["--set", "baffles=3"], "baffles = '3' is not allowed; allowed: one of none, small, large"),
    (["--rotations", "nan"], "rotations = nan is not a finite number"),
    (["--rotations", "-1"], "rotations = -1 is out of range"),
    (["--rotations", "1e300"], "rotations = 1e+300 is out of range"),
    (["--duration", "inf"], "duration = inf is not a finite number"),
    (["--duration", "-0.1"], "duration = -0.1 is out of range"),
    (["--dt", "nan"], "dt = nan is not a finite number"),
    (["--dt", "0"], "dt = 0 is out of range; allowed: a number in (0, inf) s"),
    (["--dt=-1e-5"], "dt = -1e-05 is out of range"),
    (["--dt", "inf"], "dt = inf is not a finite number"),
    (["--checkpoint-every", "-5"], "checkpoint_every = -5 is out of range"),
    (["--checkpoint-every", "nan"], "checkpoint_every = nan"),
    (["--set", "init_file=missing.csv"], "init_file = 'missing.csv' does not exist"),
    (["--set", "init_file=grains.dat"], "has an unsupported type"),
    (["--extend", "--rotations", "2"], "--extend needs --resume DIR"),
    (["--max-hours", "1", "--checkpoint-every", "0"], "max_hours = 1 h (max_wall_s = 3600 s) is given with checkpoint_every = 0"),
]


@pytest.mark.parametrize("extra, needle", BAD_CLI, ids=[" ".join(c[0]) for c in BAD_CLI])
def test_bad_cli_input_exits_2_with_one_line(capsys, isolated, extra, needle):
    (isolated / "grains.dat").write_text("x,y,radius\n")
    code, out, err = _cli(capsys, ["scene", "drum2d", *extra, "--out", str(isolated / "o")])
    assert code == 2, (code, err)
    assert needle in err, err
    assert "allowed" in err and "Traceback" not in err
    assert err.strip().count("\n") == 0, err                  # one line
    assert not (isolated / "o").exists()                       # refused before the folder


@pytest.mark.parametrize("extra, needle", [
    (["--frames", "-1"], "--frames"),
    (["--seed", "abc"], "--seed"),
    (["--seed", "-1"], "--seed"),
    (["--movie", "avi"], "--movie"),
    (["--arch", "tpu"], "--arch"),
    (["--overwrite", "--resume", "x"], "not allowed with argument"),
    (["--max-hours", "0"], "--max-hours"),
    (["--max-hours", "nan"], "--max-hours"),
    (["--max-hours", "-2"], "--max-hours"),
    (["--max-hours", "inf"], "--max-hours"),
    (["--max-hours", "1e6"], "--max-hours"),
])
def test_bad_option_values_are_usage_errors(capsys, isolated, extra, needle):
    code, out, err = _cli(capsys, ["scene", "drum2d", *extra, "--out", str(isolated / "o")])
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert not (isolated / "o").exists()


def test_cuda_without_a_gpu_is_refused_before_work(capsys, isolated):
    from ssf_taichi import runtime
    if runtime._has_nvidia():
        pytest.skip("this machine has an NVIDIA device")
    code, out, err = _cli(capsys, ["scene", "drum2d", "--arch", "cuda", "--out", str(isolated / "o")])
    assert code == 2 and "arch = 'cuda' is not available" in err, err
    assert not (isolated / "o").exists()


PARTICLE_FILES = [
    ("ragged.csv", "x,y,z,radius\n0,0,0.01,0.002\n0.01,0,0.01\n", "line 3 has 3 values"),
    ("semicolon.csv", "x;y;z;radius\n0;0;0.01;0.002\n", "is not comma-separated"),
    ("tabs.csv", "x\ty\tz\tradius\n0\t0\t0.01\t0.002\n", "is not comma-separated"),
    ("nan_radius.csv", "x,y,z,radius\n0,0,0.01,nan\n", "radius of grain 0 is nan"),
    ("neg_radius.csv", "x,y,z,radius\n0,0,0.01,-0.002\n", "radius of grain 0 is -0.002"),
    ("inf_x.csv", "x,y,z,radius\ninf,0,0.01,0.002\n", "x of grain 0 is inf"),
    ("text.csv", "x,y,z,radius\n0,0,zero,0.002\n", "column z: 'zero' is not a number"),
    ("tag_half.csv", "x,y,z,radius,tag\n0,0,0.01,0.002,0.5\n", "tag of grain 0 is 0.5"),
    ("tag_two.csv", "x,y,z,radius,tag\n0,0,0.01,0.002,2\n", "tag of grain 0 is 2"),
    ("no_header.csv", "0,0,0.01,0.002\n", "holds numbers, not column names"),
    ("empty.csv", "", "is empty"),
    ("header_only.csv", "x,y,z,radius\n", "holds no grains"),
    ("dup.csv", "x,x,z,radius\n0,0,0.01,0.002\n", "repeated column names"),
    ("partial_v.csv", "x,y,z,radius,vx\n0,0,0.01,0.002,1\n", "velocity columns vx only"),
    ("no_radius.csv", "x,y,z\n0,0,0.01\n", "missing column(s) radius"),
    ("garbage.npz", "this is not a zip archive", "is not a readable .npz archive"),
]


@pytest.mark.parametrize("name, text, needle", PARTICLE_FILES, ids=[p[0] for p in PARTICLE_FILES])
def test_malformed_particle_file_is_refused(capsys, isolated, name, text, needle):
    f = _write(isolated / name, text)
    code, out, err = _cli(capsys, ["scene", "box", "--set", f"init_file={f}", "--out", str(isolated / "o")])
    assert code == 2, err
    assert needle in err and "init_file" in err and "allowed" in err, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    assert not (isolated / "o").exists()


def test_malformed_npz_particle_file_and_trajectories(capsys, isolated):
    f = isolated / "two_d.npz"
    np.savez(f, x=np.zeros((3, 2)), y=np.zeros(3), radius=np.ones(3))
    code, _, err = _cli(capsys, ["scene", "box", "--set", f"init_file={f}", "--out", str(isolated / "o")])
    assert code == 2 and "array x has shape (3, 2)" in err, err
    bad = _write(isolated / "traj.npz", "not an archive")
    code, _, err = _cli(capsys, ["scene", "heat_drum2d", "--set", f"trajectory={bad}", "--out", str(isolated / "o")])
    assert code == 2 and "trajectory" in err and "is not a readable .npz archive" in err, err
    t = isolated / "traj_nan.npz"
    np.savez(t, times_s=np.array([0.0, 1.0]), x=np.full((2, 3, 2), np.nan), radius=np.ones(3))
    code, _, err = _cli(capsys, ["scene", "heat_drum2d", "--set", f"trajectory={t}", "--out", str(isolated / "o")])
    assert code == 2 and "NaN or inf" in err, err
    t = isolated / "traj_back.npz"
    np.savez(t, times_s=np.array([1.0, 0.5]), x=np.zeros((2, 3, 2)), radius=np.ones(3))
    code, _, err = _cli(capsys, ["pept", str(t)])
    assert code == 2 and "does not increase strictly" in err, err
    assert not (isolated / "o").exists()


def test_output_folder_checks(capsys, isolated):
    a_file = _write(isolated / "a_file", "x")
    for out, needle in [(a_file, "is an existing file"), (str(isolated / "a_file" / "below"), "lies below the file")]:
        code, _, err = _cli(capsys, ["scene", "drum2d", "--out", out])
        assert code == 2 and needle in err and "Traceback" not in err, err
    busy = isolated / "busy"           # a non-empty folder: refused, its files are kept
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    code, _, err = _cli(capsys, ["scene", "box", "--set", "n_particles=0", "--out", str(busy)])
    assert code == 2 and "is not empty (notes.txt)" in err and "--overwrite" in err, err
    assert (busy / "notes.txt").read_text() == "mine"
    empty = isolated / "empty"         # an empty folder is used
    empty.mkdir()
    code, _, err = _cli(capsys, ["scene", "box", "--set", "n_particles=0", "--out", str(empty)])
    assert code == 2 and "built no grains" in err, err      # got past the folder check
    used = isolated / "used"           # a folder holding a run: refused, --overwrite replaces it
    used.mkdir()
    (used / "metrics.csv").write_text("time_s\n0.0\n")
    code, _, err = _cli(capsys, ["scene", "drum2d", "--out", str(used)])
    assert code == 2 and "holds a previous run (metrics.csv)" in err, err
    assert "--overwrite" in err and "--resume" in err, err
    code, _, err = _cli(capsys, ["scene", "box", "--set", "n_particles=0", "--out", str(used), "--overwrite"])
    assert code == 2 and "built no grains" in err, err
    assert (used / "metrics.csv").exists()     # a refused run does not clean the previous one
    code, _, err = _cli(capsys, ["scene", "drum2d", "--resume", str(busy)])
    assert code == 2 and "checkpoint.npz" in err and "does not exist" in err, err
    code, _, err = _cli(capsys, ["scene", "drum2d", "--resume", str(isolated / "nowhere")])
    assert code == 2 and "--resume" in err and "does not exist" in err, err
    if os.geteuid() != 0:      # root writes anywhere
        ro = isolated / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            code, _, err = _cli(capsys, ["scene", "drum2d", "--out", str(ro / "run")])
            assert code == 2 and "cannot be written" in err, err
        finally:
            ro.chmod(0o700)


def test_refusals_after_init_but_before_any_compile(capsys, isolated, monkeypatch):
    """Zero grains, baffle vs radius, fill vs count, rotations of a bed at rest, and memory (bed
    and grid) are refused before settling: no folder is left, one line each."""
    cases = [
        (["box", "--set", "n_particles=0"], "built no grains (n_particles = 0)"),
        (["drum2d", "--set", "diameter=0.1", "--set", "baffles=large", "--set", "baffle_length=0.06"],
         "baffle_length = 0.06 m must be < drum radius 0.05 m"),
        (["drum2d", "--set", "diameter=0.08", "--set", "fill=0.9"], "n_particles = "),
        (["heat_drum2d", "--set", "rpm=0", "--rotations", "1"], "needs a turning drum (rpm = 0)"),
    ]
    for argv, needle in cases:
        code, _, err = _cli(capsys, ["scene", *argv, "--out", str(isolated / "o")])
        assert code == 2 and needle in err and err.strip().count("\n") == 0, err
        assert not (isolated / "o").exists(), argv
    monkeypatch.setenv("SSF_MEMORY_AVAILABLE", str(200 * 2 ** 20))   # a 200 MiB machine
    code, _, err = _cli(capsys, ["scene", "drum3d", "--set", "n_particles=1000000", "--out", str(isolated / "o")])
    assert code == 2 and "n_particles = 1000000 grains" in err and "reduce n_particles" in err, err
    monkeypatch.setenv("SSF_MEMORY_AVAILABLE", str(2 ** 30))
    code, _, err = _cli(capsys, ["scene", "drum3d", "--set", "diameter=3", "--set", "length=3",
                                 "--set", "n_particles=1000", "--out", str(isolated / "o")])
    assert code == 2 and "cell grid" in err and "reduce the size of the container" in err, err
    assert not (isolated / "o").exists()


def test_huge_drum3d_bed_is_generated_layer_by_layer():
    """The 3 m x 3 m drum the tester ran allocated 17 GB before settling: the lattice is now
    made one layer at a time, so picking the grains takes memory in proportion to them."""
    import resource
    from ssf_taichi import fill
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    x = fill.cubic_in_cylinder(1.5, 3.0, 20000, 0.0049, rng=np.random.default_rng(0))
    grown_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert x.shape == (20000, 3) and grown_kb < 400 * 1024, grown_kb   # < 400 MB (full lattice: ~17 GB)


# ------------------------------------------------------------------ Python API

BAD_API = [
    (dict(rotations=True), "rotations = True is not a number"),
    (dict(rotations="3"), "rotations = '3' is not a number"),
    (dict(duration_s=float("nan")), "duration = nan is not a finite number"),
    (dict(seed=2.5), "seed = 2.5 is not an integer"),
    (dict(seed=-1), "seed = -1 is out of range"),
    (dict(frames=1.5), "frames = 1.5 is not an integer"),
    (dict(frames=-1), "frames = -1 is out of range"),
    (dict(dt=float("inf")), "dt = inf is not a finite number"),
    (dict(movie="avi"), "movie = 'avi' is not allowed"),
    (dict(arch="tpu"), "arch = 'tpu' is not allowed"),
    (dict(precision="f16"), "precision = 'f16' is not allowed"),
    (dict(overrides=[("fill", 0.3)]), "overrides"),
    (dict(overrides={"fill": float("nan")}), "fill = nan is not a finite number"),
    (dict(overrides={"n_particles": 12.7}), "n_particles = 12.7 is not valid"),
    (dict(overrides={"n_particles": True}), "n_particles = True is not valid"),
    (dict(overrides={"baffles": 3}), "baffles = 3 is not allowed"),
    (dict(overrides={"init_file": 5}), "init_file = 5 is not valid"),
    (dict(overrides={"fill": np.float64("nan")}), "fill = nan"),
    (dict(stop_when=5), "stop_when = 5"),
    (dict(metrics_every_s=0.0), "metrics_every_s = 0 is out of range"),
    (dict(checkpoint_every_s=-1.0), "checkpoint_every = -1 is out of range"),
    (dict(overwrite=True, resume=True, out_dir="o"), "both given"),
    (dict(resume=True, out_dir=None), "--resume needs the run folder"),
    (dict(out_dir=5), "out = 5 is not allowed; allowed: a string"),
    (dict(live="yes"), "live = 'yes' is not allowed; allowed: true or false"),
    (dict(rotations=1.0, duration_s=1.0), "both given"),
    (dict(extend=True, resume=True, out_dir="o"), "--extend needs --resume DIR and the new total length"),
    (dict(extend=1, resume=True, out_dir="o", rotations=2.0), "extend = 1 is not allowed"),
    (dict(max_wall_s=0.0), "max_wall_s = 0 is out of range"),
    (dict(max_wall_s=float("nan")), "max_wall_s = nan is not a finite number"),
    (dict(max_wall_s=60.0, checkpoint_every_s=0.0), "max_wall_s = 60 s) is given with checkpoint_every = 0"),
]


@pytest.mark.parametrize("kw, needle", BAD_API, ids=[str(c[0])[:40] for c in BAD_API])
def test_bad_api_arguments_raise_one_line(isolated, kw, needle):
    from ssf_taichi.run import run_scene
    kw = dict(kw)
    kw.setdefault("out_dir", str(isolated / "o"))
    with pytest.raises(SSFInputError) as ei:
        run_scene("drum2d", kw.pop("overrides", None), log=lambda s: None, progress=False, **kw)
    msg = str(ei.value)
    assert needle in msg and "allowed" in msg and "\n" not in msg, msg
    assert not (isolated / "o").exists()


def test_subprocess_refusals_show_no_traceback(tmp_path, ssf_cache):
    f = _write(tmp_path / "ragged.csv", "x,y,z,radius\n0,0,0.01,0.002\n1,2\n")
    env = dict(os.environ, SSF_CACHE=str(ssf_cache),
               PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    for argv, needle in [(["drum2d", "--set", "fill=nan"], "fill = nan"),
                         (["box", "--set", f"init_file={f}"], "line 3 has 2 values"),
                         (["drum2d", "--out", f], "is an existing file")]:
        res = subprocess.run([sys.executable, "-m", "ssf_taichi", "scene", *argv, "--no-progress"],
                             capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
        assert res.returncode == 2, res.stderr
        assert "Traceback" not in res.stderr and needle in res.stderr, res.stderr
        assert res.stderr.strip().count("\n") == 0, res.stderr


# ------------------------------------------------------------------ signals, checkpoint, resume

RUN = ["--set", "n_particles=60", "--set", "diameter=0.12", "--set", "baffles=small",
       "--set", "baffle_length=0.03", "--set", "settle_time=0.05", "--set", "rpm=30",
       "--duration", "1.0", "--frames", "4", "--movie", "gif", "--no-progress", "--checkpoint-every", "1e-6"]


def _overrides():
    return dict(kv.split("=", 1) for kv in RUN[1:12:2])


def _child(args, env, cwd):
    return subprocess.Popen([sys.executable, "-m", "ssf_taichi", "scene", "drum2d", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)


def _wait_for_checkpoint_then(proc, out: Path, sig, rng, summaries: list, min_step: int):
    """Poll summary.json (each read must be valid JSON) until a checkpoint at `min_step` or
    later exists, wait a random 0-0.1 s, send `sig`; returns (exit code, stderr)."""
    t0 = time.time()
    while time.time() - t0 < 180:
        f = out / "summary.json"
        if f.exists():
            s = json.loads(f.read_text())      # never half-written
            summaries.append(s["status"])
            if s.get("checkpoint", {}).get("step", -1) >= min_step:
                break
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, 0.1))
    proc.send_signal(sig)
    out_, err = proc.communicate(timeout=180)
    return proc.returncode, err


def test_sigkill_sigterm_resume_equals_uninterrupted_run(tmp_path, ssf_cache, monkeypatch):
    from ssf_taichi import checkpoint
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    rng = random.Random()
    # the uninterrupted reference, in-process (also settles and caches the bed)
    ref = tmp_path / "ref"
    s_ref = run_scene("drum2d", _overrides(), duration_s=1.0, out_dir=ref, frames=4, movie="gif",
                      progress=False, checkpoint_every_s=1e9, log=lambda s: None)   # only the final one
    assert s_ref["status"] == "completed"
    assert abs(s_ref["parameters_si"]["fill_effective"] - 0.122) < 0.001   # 60 grains, not fill = 0.33
    warn = [w for w in s_ref["warnings"] if "entropy of mixing" in w and "not meaningful" in w]
    assert len(warn) == 1 and "a random mixture of these grains reaches only S = 0." in warn[0]
    assert s_ref["resources"]["total_bytes"] > 0 and s_ref["resources"]["grid_cells"] > 0
    # the DEM time is estimated for the kernel the run chose (60 grains: serial)
    assert s_ref["kernel"] == "serial" and "(serial kernel," in s_ref["resources"]["dem_time_note"]

    env = dict(os.environ, SSF_CACHE=str(ssf_cache),
               PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    out = tmp_path / "run"
    seen = []
    n = s_ref["steps"]
    code, err = _wait_for_checkpoint_then(_child([*RUN, "--out", str(out)], env, tmp_path), out,
                                          signal.SIGKILL, rng, seen, int(rng.uniform(0.02, 0.4) * n))
    assert code == -signal.SIGKILL, err[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "running" and set(seen) == {"running"}   # killed: no chance to write more
    k1 = checkpoint.load(out / "checkpoint.npz")["meta"]["step"]   # may be newer than the summary says
    assert k1 >= s["checkpoint"]["step"]

    code, err = _wait_for_checkpoint_then(_child(["--resume", str(out), "--no-progress"], env, tmp_path),
                                          out, signal.SIGTERM, rng, seen, k1 + int(rng.uniform(0.02, 0.2) * n))
    assert code == 143, err[-3000:]
    assert "interrupted by SIGTERM" in err and "Traceback" not in err, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and "SIGTERM" in s["error"]
    assert s["resumed"][0]["from_step"] == k1
    assert (out / "movie.gif").stat().st_size > 0 and (out / "plots" / "entropy.png").stat().st_size > 0

    res = subprocess.run([sys.executable, "-m", "ssf_taichi", "scene", "drum2d", "--resume", str(out),
                          "--set", "n_particles=60", "--no-progress"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and len(s["resumed"]) == 2
    assert s["steps"] == s_ref["steps"]
    assert s["results"] == json.loads((ref / "summary.json").read_text())["results"]
    assert (out / "metrics.csv").read_text() == (ref / "metrics.csv").read_text()
    a = checkpoint.load(ref / "checkpoint.npz")["fields"]
    b = checkpoint.load(out / "checkpoint.npz")["fields"]
    for k in ("s.x", "s.v", "nl.nbr"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for k in range(4):
        f = f"frames/frame_{k:05d}.png"
        assert (out / f).read_bytes() == (ref / f).read_bytes(), f
    # a completed run is not resumed again; --overwrite replaces it
    res = subprocess.run([sys.executable, "-m", "ssf_taichi", "scene", "drum2d", "--resume", str(out)],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert res.returncode == 2 and "holds a completed run" in res.stderr, res.stderr[-2000:]


def test_bonded_bed_resumes_exactly_in_process(tmp_path, ssf_cache, monkeypatch):
    """A scene with a physics module (hyphal bonds: per-bond fields, a count, seeded strengths)
    stopped by SIGTERM from inside the run (status interrupted; the run ends its chunk of steps
    and writes a checkpoint there, the only one: periodic checkpoints are off) and resumed
    through the Python API gives the metrics and bonds of the uninterrupted run, bit for bit."""
    from ssf_taichi.errors import RunInterrupted
    from ssf_taichi import checkpoint
    from ssf_taichi.run import run_scene
    from scenes import bonds2d
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    over, dur = dict(bonds2d.SMOKE_TEST["set"]), bonds2d.SMOKE_TEST["duration_s"]
    # metrics every tenth of the run: a chunk spans several launches (guards every 200 steps)
    kw = dict(frames=0, movie="none", progress=False, log=lambda s: None, metrics_every_s=dur / 10)
    ref = run_scene("bonds2d", over, duration_s=dur, out_dir=tmp_path / "ref", checkpoint_every_s=1e9, **kw)
    rows = {"n": 0}

    def stop(row):
        rows["n"] += 1
        if rows["n"] == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return False
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_scene("bonds2d", over, duration_s=dur, out_dir=out, checkpoint_every_s=1e9, stop_when=stop, **kw)
    s = json.loads((out / "summary.json").read_text())
    meta = checkpoint.load(out / "checkpoint.npz")["meta"]
    assert s["status"] == "interrupted" and "SIGTERM" in s["error"] and rows["n"] == 3
    assert meta["status"] == "interrupted" and meta["step"] == s["steps"] == s["checkpoint"]["step"] > 0
    assert meta["step"] % meta["metric_every"] != 0, meta   # stopped inside a metrics chunk
    with pytest.raises(SSFInputError, match="holds a previous run"):
        run_scene("bonds2d", over, duration_s=dur, out_dir=out, **kw)
    with pytest.raises(SSFInputError, match=r"--set strength = '30' differs from the checkpoint"):
        run_scene("bonds2d", {"strength": "30"}, out_dir=out, resume=True, **kw)
    # a checkpoint this code cannot restore: refused, and the folder stays as it was (resumable)
    before = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}

    def cannot(*_a):
        raise SSFInputError("checkpoint field nl.off does not exist in this run's simulation")
    with monkeypatch.context() as mp:
        mp.setattr(checkpoint, "restore", cannot)
        with pytest.raises(SSFInputError, match="--resume: the checkpoint .* cannot be restored .*nl.off"):
            run_scene("bonds2d", None, out_dir=out, resume=True, **kw)
    after = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    assert after.keys() == before.keys()
    assert after["checkpoint.npz"] == before["checkpoint.npz"]
    assert before["metrics.csv"].startswith(after["metrics.csv"])   # at most cut back to the checkpoint's rows
    assert json.loads(after["summary.json"])["status"] in ("interrupted", "running")
    res = run_scene("bonds2d", None, out_dir=out, resume=True, **kw)
    assert res["status"] == "completed" and res["results"]["bonds"] == ref["results"]["bonds"]
    assert (out / "metrics.csv").read_text() == (tmp_path / "ref" / "metrics.csv").read_text()
    a = checkpoint.load(tmp_path / "ref" / "checkpoint.npz")["fields"]
    b = checkpoint.load(out / "checkpoint.npz")["fields"]
    assert set(a) == set(b) and any("bonds" in k for k in a)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_extend_continues_a_finished_run_as_if_it_had_been_longer(tmp_path, ssf_cache, monkeypatch):
    """`--extend` takes a finished run on to a longer total length at its own cadence: the
    outputs are those of a run started with the longer length (same sample times and frames,
    values to round-off: 1.5e-16 m in the positions), without the extra sample the short run took at its end."""
    from ssf_taichi import checkpoint
    from ssf_taichi.run import run_scene
    from scenes import drum2d
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    over = dict(drum2d.SMOKE_TEST["set"], rpm="30")
    dur = 0.0503
    kw = dict(movie="gif", progress=False, log=lambda s: None, checkpoint_every_s=1e9)
    out = tmp_path / "run"
    short = run_scene("drum2d", over, duration_s=dur, out_dir=out, frames=4, **kw)
    meta = checkpoint.load(out / "checkpoint.npz")["meta"]
    assert meta["n_steps"] % meta["metric_every"] != 0      # the short run sampled once off the cadence
    assert "resumed" not in short
    with pytest.raises(SSFInputError, match="holds a completed run"):
        run_scene("drum2d", None, out_dir=out, resume=True, **kw)
    with pytest.raises(SSFInputError, match=r"duration = '0.04 s' is not longer; allowed: more than the run's own 0.0503 s"):
        run_scene("drum2d", None, duration_s=0.04, out_dir=out, resume=True, extend=True, **kw)
    with pytest.raises(SSFInputError, match=r"--set rpm = '5' differs from the checkpoint"):
        run_scene("drum2d", {"rpm": "5"}, duration_s=2 * dur, out_dir=out, resume=True, extend=True, **kw)
    # a checkpoint that cannot be restored: the finished run's summary and metrics are put back
    before = {n: (out / n).read_bytes() for n in ("summary.json", "metrics.csv")}

    def cannot(*_a):
        raise SSFInputError("checkpoint field nl.off does not exist in this run's simulation")
    with monkeypatch.context() as mp:
        mp.setattr(checkpoint, "restore", cannot)
        with pytest.raises(SSFInputError, match="cannot be restored"):
            run_scene("drum2d", None, duration_s=2 * dur, out_dir=out, resume=True, extend=True, **kw)
    assert {n: (out / n).read_bytes() for n in before} == before

    # extended, stopped part-way (a checkpoint at every sample until then), then resumed plainly:
    # the resume keeps the extended run's length and cadence
    def stop(row):
        if row["time_s"] > 1.5 * dur:
            raise KeyboardInterrupt
        return False
    with pytest.raises(KeyboardInterrupt):
        run_scene("drum2d", None, rotations=2 * short["rotations"], out_dir=out, resume=True, extend=True,
                  stop_when=stop, **dict(kw, checkpoint_every_s=1e-9))
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    ext = run_scene("drum2d", None, out_dir=out, resume=True, **kw)
    ref = run_scene("drum2d", over, duration_s=2 * dur, out_dir=tmp_path / "ref", frames=7,
                    metrics_every_s=meta["metric_every"] * short["dt_s"], **kw)
    assert ext["status"] == "completed" and ext["steps"] == ref["steps"] == 2 * meta["n_steps"] + 1
    assert ext["duration_s"] == pytest.approx(2 * dur, rel=1e-12)
    assert len(ext["resumed"]) == 2 and ext["resumed"][0] == dict(
        from_step=meta["n_steps"], from_time_s=meta["time_s"], from_wall_time_s=short["wall_time_s"],
        extended_from_duration_s=dur, extended_to_duration_s=ext["duration_s"])
    assert "extended_from_duration_s" not in ext["resumed"][1]
    assert ext["frames_written"] == ref["frames_written"] == 7
    # times add up over the resume: this segment's DEM time on top of the first run's total
    assert ext["total_time_s"] >= short["total_time_s"] + (ext["wall_time_s"] - short["wall_time_s"])
    read = lambda f: np.genfromtxt(f, delimiter=",", names=True)
    a, b = read(out / "metrics.csv"), read(tmp_path / "ref" / "metrics.csv")
    assert a.shape == b.shape and a.dtype.names == b.dtype.names
    np.testing.assert_array_equal(a["time_s"], b["time_s"])
    for col in ("entropy", "surface_angle_deg", "kinetic_energy_J"):
        np.testing.assert_allclose(a[col], b[col], rtol=1e-9, err_msg=col)
    fa = checkpoint.load(out / "checkpoint.npz")
    fb = checkpoint.load(tmp_path / "ref" / "checkpoint.npz")
    np.testing.assert_allclose(fa["fields"]["s.x"], fb["fields"]["s.x"], rtol=0, atol=1e-12)
    assert (out / "movie.gif").stat().st_size > 0


def _interrupt_at(n):
    """A stop rule (run_scene's stop_when) that raises KeyboardInterrupt at its n-th sample, and
    the dict counting the samples."""
    seen = {"n": 0}

    def stop(row):
        seen["n"] += 1
        if seen["n"] == n:
            raise KeyboardInterrupt
        return False
    return stop, seen


def test_sweep_continues_an_interrupted_run_from_its_checkpoint(tmp_path, ssf_cache, monkeypatch):
    """A sweep run stopped part-way (here a KeyboardInterrupt from its stop rule after 40
    samples, checkpoints at every sample) is continued by the next `run_sweep` from its
    checkpoint, not started afresh: the finished run says where it resumed, and its metrics
    equal those of an uninterrupted run bit for bit."""
    pytest.importorskip("distributed")
    from ssf_taichi.sweep import run_one, run_sweep
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    scene = str(REPO / "tests" / "data" / "sweep_probe_scene.py")
    stop, seen = _interrupt_at(40)
    threads_env = os.environ.get("TI_CPU_MAX_NUM_THREADS")
    ref = run_one(scene, {"k": "1"}, 0, None, 0.002, tmp_path / "ref", extra=dict(checkpoint_every_s=1e9))
    assert ref["status"] == "completed"
    # one thread for the run, and the caller's environment left as it was (an in-process sweep
    # once left every later Taichi runtime of the process with one thread)
    assert json.loads((tmp_path / "ref" / "summary.json").read_text())["threads"] == 1
    assert os.environ.get("TI_CPU_MAX_NUM_THREADS") == threads_env
    out = tmp_path / "sw"
    first = run_one(scene, {"k": "1"}, 0, None, 0.002, out / "runs" / "k=1_seed0",
                    extra=dict(checkpoint_every_s=1e-9, stop_when=stop))
    assert first["status"] == "interrupted" and seen["n"] == 40
    res = run_sweep(scene, {"k": ["1"]}, duration_s=0.002, out_dir=out, workers=1, progress=False,
                    log=lambda s: None)
    assert res["runs"][0]["status"] == "completed" and res["skipped"] == 0
    run = out / "runs" / "k=1_seed0"
    s = json.loads((run / "summary.json").read_text())
    assert len(s["resumed"]) == 1 and s["resumed"][0]["from_step"] > 0
    assert not (out / "runs" / "k=1_seed0.previous").exists()     # not moved aside and rerun
    assert (run / "metrics.csv").read_text() == (tmp_path / "ref" / "metrics.csv").read_text()
    assert "resuming from" in (run / "log.txt").read_text()


def test_a_retried_sweep_run_goes_on_from_its_checkpoint(tmp_path, ssf_cache, monkeypatch):
    """dask runs a task again on another worker when the worker running it dies (killed, out
    of memory), with the arguments it was submitted with: the retry finds the sweep's own try
    in the run folder and goes on from its checkpoint (the same metrics as an uninterrupted
    run), or, without a checkpoint, starts afresh over it, or reads a finished one back; it is
    not refused as 'a previous run'. A folder of another run (another seed) still is."""
    from ssf_taichi.sweep import run_one
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    ref = run_one(PROBE, {"k": "1"}, 0, None, 0.002, tmp_path / "ref", extra=dict(checkpoint_every_s=1e9))
    assert ref["status"] == "completed"
    tried, bare, other = tmp_path / "tried", tmp_path / "bare", tmp_path / "other"
    for folder in (tried, bare, other):      # a first try of the run in each, stopped part-way
        first = run_one(PROBE, {"k": "1"}, 0, None, 0.002, folder,
                        extra=dict(checkpoint_every_s=1e-9, stop_when=_interrupt_at(30)[0]))
        assert first["status"] == "interrupted"
    (bare / "checkpoint.npz").unlink()
    for folder, resumed in ((tried, 1), (bare, 0)):
        again = run_one(PROBE, {"k": "1"}, 0, None, 0.002, folder)     # resume=False, as submitted
        assert again["status"] == "completed", again
        s = json.loads((folder / "summary.json").read_text())
        assert len(s.get("resumed") or []) == resumed
        assert (folder / "metrics.csv").read_text() == (tmp_path / "ref" / "metrics.csv").read_text()
        assert "worker stopped before the run ended" in (folder / "log.txt").read_text()
    # a retry after the run had finished reads it back; another run's folder stays refused
    # (here: the same folder asked for with another seed), its checkpoint untouched
    before = {f: (tried / f).read_bytes() for f in ("summary.json", "metrics.csv", "log.txt")}
    assert run_one(PROBE, {"k": "1"}, 0, None, 0.002, tried)["status"] == "completed"
    assert {f: (tried / f).read_bytes() for f in before} == before      # not run again
    kept = (other / "checkpoint.npz").read_bytes()
    row = run_one(PROBE, {"k": "1"}, 1, None, 0.002, other)
    assert "holds a previous run" in row["error"]
    assert (other / "checkpoint.npz").read_bytes() == kept


PROBE = str(REPO / "tests" / "data" / "sweep_probe_scene.py")


def test_max_hours_stops_with_a_checkpoint_and_resume_finishes_the_run(capsys, isolated):
    """--max-hours: a run past its wall-time limit stops between launches as on a stop signal,
    with a checkpoint, summary.json 'interrupted' naming the limit and exit status 75; --resume
    takes it to the same end as a run without a limit (the same metrics, bit for bit)."""
    from ssf_taichi import checkpoint
    args = ["scene", PROBE, "--duration", "0.002", "--frames", "0", "--movie", "none", "--no-progress"]
    code, _, err = _cli(capsys, [*args, "--out", str(isolated / "ref")])
    assert code == 0, err
    ref = json.loads((isolated / "ref" / "summary.json").read_text())
    out = isolated / "lim"
    code, _, err = _cli(capsys, [*args, "--out", str(out), "--max-hours", "1e-9"])
    assert code == 75, err
    assert "stopped at the wall-time limit" in err and f"continue with --resume {out}" in err, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and "wall-time limit" in s["error"]
    ck = checkpoint.load(out / checkpoint.FILE_NAME)
    assert ck["meta"]["status"] == "interrupted" and ck["meta"]["step"] < ref["steps"]
    code, _, err = _cli(capsys, ["scene", PROBE, "--resume", str(out), "--no-progress"])
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == ref["steps"] and len(s["resumed"]) == 1
    assert (out / "metrics.csv").read_text() == (isolated / "ref" / "metrics.csv").read_text()


def test_resumed_run_ends_where_its_stop_rule_already_holds(isolated):
    """A run stopped (here by its wall-time limit) at a sample where its stop rule holds ends
    there on --resume, as the uninterrupted run would have, instead of running on to the next
    sample; `extend` still takes such a run on."""
    from ssf_taichi import checkpoint
    from ssf_taichi.errors import WallTimeLimit
    from ssf_taichi.run import run_scene
    from ssf_taichi.sweep import HeldAbove
    out = isolated / "r"
    kw = dict(progress=False, log=lambda s: None)
    with pytest.raises(WallTimeLimit):
        run_scene(PROBE, duration_s=0.002, out_dir=str(out), frames=0, movie="none", max_wall_s=1e-9, **kw)
    step0 = checkpoint.load(out / checkpoint.FILE_NAME)["meta"]["step"]
    always = HeldAbove("kinetic_energy_J", -1.0, rotations=None, seconds=0.0)   # holds at every sample
    s = run_scene(PROBE, out_dir=str(out), resume=True, stop_when=always, **kw)
    assert s["status"] == "completed" and s.get("stopped_early") is True
    assert s["steps"] == step0, (s["steps"], step0)


def test_sweep_max_hours_leaves_runs_to_the_same_command(capsys, tmp_path, ssf_cache, monkeypatch):
    """A sweep's wall-time limit: runs that would start after it are not started (no folder,
    status 'not started'); a run under way at the limit stops with a checkpoint; the same sweep
    without a limit then starts the one and continues the other from its checkpoint; the CLI
    exits 75 while runs are left."""
    pytest.importorskip("distributed")
    from ssf_taichi.sweep import NOT_STARTED, run_one, run_sweep, stopped_by_time
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    out = tmp_path / "sw"
    kw = dict(duration_s=0.002, out_dir=out, workers=1, progress=False, log=lambda s: None)
    late = run_sweep(PROBE, {"k": ["1", "2"]}, deadline=time.time() - 1.0, **kw)
    assert [r["status"] for r in late["runs"]] == [NOT_STARTED, NOT_STARTED]
    assert all(stopped_by_time(r) for r in late["runs"])
    assert not (out / "runs" / "k=1_seed0").exists() and not (out / "runs" / "k=2_seed0").exists()
    # a run whose limit comes during its setup stops at its first launch, with a checkpoint
    row = run_one(PROBE, {"k": "1"}, 0, None, 0.002, out / "runs" / "k=1_seed0", deadline=time.time() + 0.05)
    assert row["status"] == "interrupted" and stopped_by_time(row), row
    assert (out / "runs" / "k=1_seed0" / "checkpoint.npz").is_file()
    res = run_sweep(PROBE, {"k": ["1", "2"]}, **kw)
    assert [r["status"] for r in res["runs"]] == ["completed", "completed"]
    assert not any(stopped_by_time(r) for r in res["runs"])
    s1 = json.loads((out / "runs" / "k=1_seed0" / "summary.json").read_text())
    assert len(s1["resumed"]) == 1 and not (out / "runs" / "k=1_seed0.previous").exists()
    assert "resumed" not in json.loads((out / "runs" / "k=2_seed0" / "summary.json").read_text())
    code, _, err = _cli(capsys, ["sweep", PROBE, "--grid", "k=3", "--duration", "0.002", "--workers", "1",
                                 "--no-progress", "--out", str(out), "--max-hours", "1e-9"])
    assert code == 75 and "--max-hours limit" in err, (code, err)


def _stop_at_first_sample(params):
    """Sweep options: the k = 2 run ends at its first metrics sample (its stop rule holds at once)."""
    from ssf_taichi.sweep import HeldAbove
    return dict(stop_when=HeldAbove("kinetic_energy_J", -1.0, rotations=None, seconds=0.0)) if params["k"] == 2 else {}


def test_sweep_extend_takes_finished_runs_to_a_longer_length(tmp_path, ssf_cache, monkeypatch):
    """`run_sweep(extend=True)` with a longer run length continues each finished run from its
    final checkpoint (not afresh) and counts a run that its stop rule ended early as finished;
    without `extend` the same call runs it again from the start."""
    pytest.importorskip("distributed")
    from ssf_taichi.sweep import run_sweep
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    scene = str(REPO / "tests" / "data" / "sweep_probe_scene.py")
    out = tmp_path / "sw"
    kw = dict(out_dir=out, workers=1, progress=False, log=lambda s: None, options=_stop_at_first_sample)
    first = run_sweep(scene, {"k": ["1", "2"]}, duration_s=0.002, **kw)
    assert [r["status"] for r in first["runs"]] == ["completed", "completed"]
    s2 = json.loads((out / "runs" / "k=2_seed0" / "summary.json").read_text())
    assert s2.get("stopped_early") is True
    s1 = json.loads((out / "runs" / "k=1_seed0" / "summary.json").read_text())
    logs = []
    res = run_sweep(scene, {"k": ["1", "2"]}, duration_s=0.004, extend=True, **dict(kw, log=logs.append))
    assert [r["status"] for r in res["runs"]] == ["completed", "completed"] and res["skipped"] == 1
    assert any("1 runs are extended to the new length: k=1_seed0" in m for m in logs), logs
    e1 = json.loads((out / "runs" / "k=1_seed0" / "summary.json").read_text())
    assert e1["duration_s"] == 0.004 and e1["steps"] == int(round(0.004 / e1["dt_s"]))
    assert e1["resumed"][-1]["from_step"] == s1["steps"] and e1["resumed"][-1]["extended_from_duration_s"] == 0.002
    assert not (out / "runs" / "k=1_seed0.previous").exists()
    assert json.loads((out / "runs" / "k=2_seed0" / "summary.json").read_text())["steps"] == s2["steps"]
    # planned longer than now asked, but its stop rule ended it inside the asked length: finished
    shorter = run_sweep(scene, {"k": ["2"]}, duration_s=0.003, extend=True, **kw)
    assert shorter["skipped"] == 1 and not (out / "runs" / "k=2_seed0.previous").exists()
    # without extend, a longer length is a different run: started again, the old one kept aside
    again = run_sweep(scene, {"k": ["1"]}, duration_s=0.006, **kw)
    assert again["skipped"] == 0 and (out / "runs" / "k=1_seed0.previous").exists()
    assert "resumed" not in json.loads((out / "runs" / "k=1_seed0" / "summary.json").read_text())
    # extending never shortens: a run longer than asked counts as finished
    assert run_sweep(scene, {"k": ["1"]}, duration_s=0.004, extend=True, **kw)["skipped"] == 1
    # a second run set aside keeps the first one (.previous2)
    run_sweep(scene, {"k": ["1"]}, duration_s=0.002, **kw)
    assert (out / "runs" / "k=1_seed0.previous").exists() and (out / "runs" / "k=1_seed0.previous2").exists()


def test_dem_time_estimate_follows_kernel_and_threads():
    """The run plan's DEM time: the partitioned kernel on 2 threads at 1 / (2 x 0.9) of the
    serial time; the parallel kernel and one-thread runs as serial; geometry at 0.3 grain."""
    from ssf_taichi.resources import PARTITIONED_GAIN_PER_THREAD, REFERENCE_NS_PER_GRAIN_STEP, dem_time
    serial = dem_time(36000, 12960, 1000, "serial", 2)["dem_time_s"]
    assert serial == pytest.approx(1000 * (36000 + 0.3 * 12960) * REFERENCE_NS_PER_GRAIN_STEP * 1e-9)
    part = dem_time(36000, 12960, 1000, "partitioned", 2)
    assert part["dem_time_s"] == pytest.approx(serial / (2 * PARTITIONED_GAIN_PER_THREAD))
    assert "partitioned kernel, 2 threads" in part["dem_time_note"]
    assert dem_time(36000, 0, 1000, "partitioned", 1)["dem_time_s"] == pytest.approx(
        dem_time(36000, 0, 1000, "serial", 1)["dem_time_s"])
    assert dem_time(36000, 0, 1000, "parallel", 2)["dem_time_s"] == pytest.approx(
        dem_time(36000, 0, 1000, "serial", 2)["dem_time_s"])


def test_stop_signals_defer_the_first_signal_in_the_time_loop():
    """In the time loop the first SIGINT/SIGTERM is only recorded (the run stops after the
    current launch and checkpoints there); a second one raises at once; outside the loop the
    first one raises; after the run (disarmed) signals are only recorded."""
    from ssf_taichi.errors import RunInterrupted
    from ssf_taichi.run import _StopSignals
    s = _StopSignals()
    s.deferred = True
    s._handle(signal.SIGTERM, None)
    assert s.pending and s.armed and s.received == signal.SIGTERM
    with pytest.raises(RunInterrupted) as e:
        s._handle(signal.SIGINT, None)
    assert e.value.exit_status == 130 and not s.armed           # the signal that stopped it at once
    s2 = _StopSignals()
    with pytest.raises(RunInterrupted):
        s2._handle(signal.SIGINT, None)
    s2._handle(signal.SIGTERM, None)                             # disarmed: recorded, no raise
    s3 = _StopSignals()
    s3.deferred = True
    s3._handle(signal.SIGINT, None)
    with pytest.raises(RunInterrupted) as e:
        s3.raise_pending()
    assert e.value.exit_status == 130
