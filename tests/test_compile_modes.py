"""The suite compiles kernels with LLVM's lowest level, without Taichi's IR optimisations and with
one-line source references (tests/conftest.py: compiling is most of the suite's time); users run
Taichi's defaults. The same short drum run under both modes must give the same bed to round-off:
a kernel that the optimiser changes, or a test that passes only because of the light compile,
breaks this.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RUN = ["-m", "ssf_taichi", "scene", "drum2d", "--set", "n_particles=60", "--set", "diameter=0.12",
       "--set", "settle_time=0.05", "--duration", "0.2", "--frames", "0", "--movie", "none",
       "--no-progress", "--threads", "1"]


def _run(tmp_path, name, light):
    env = dict(os.environ, SSF_CACHE=str(tmp_path / name / "cache"),     # each settles its own bed
               TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path / name / "kernels"))  # and compiles afresh
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    for key in ("TI_OPT_LEVEL", "TI_ADVANCED_OPTIMIZATION", "SSF_SHORT_SOURCE_INFO"):
        env.pop(key, None)
    if light:
        env.update(TI_OPT_LEVEL="0", TI_ADVANCED_OPTIMIZATION="0", SSF_SHORT_SOURCE_INFO="1")
    out = tmp_path / name / "run"
    res = subprocess.run([sys.executable, *RUN, "--out", str(out)], capture_output=True, text=True,
                         env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())["results"], np.load(out / "checkpoint.npz")


def test_light_and_default_compiles_give_the_same_run(tmp_path):
    res_light, ck_light = _run(tmp_path, "light", True)
    res_default, ck_default = _run(tmp_path, "default", False)
    assert res_light.keys() == res_default.keys()
    for key, value in res_light.items():
        if isinstance(value, float):
            assert np.isclose(value, res_default[key], rtol=1e-9, atol=1e-12), key
        else:
            assert value == res_default[key], key
    compared = 0
    for key in ck_light.files:
        a, b = ck_light[key], ck_default[key]
        if a.dtype.kind == "f" and a.size > 1:       # state arrays (the host blobs hold wall times)
            assert a.shape == b.shape, key
            assert np.allclose(a, b, rtol=1e-9, atol=1e-12), (key, float(np.abs(a - b).max()))
            compared += 1
    assert compared >= 5           # positions, velocities, forces, ... were compared
    x_light, x_default = ck_light["f0"], ck_default["f0"]
    assert x_light.shape == (60, 2) and np.ptp(x_light) > 0.05      # a bed, not an empty array


def test_short_source_info_still_names_the_failing_line(ti_cpu):
    """With the one-line source references (runtime.short_source_info, on in this suite) a
    kernel that does not compile is still reported with its file, line and source text."""
    import taichi as ti

    from ssf_taichi import runtime

    from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext

    # runtime.init (the ti_cpu fixture) installed it, because conftest set the variable
    assert os.environ.get("SSF_SHORT_SOURCE_INFO") == "1"
    assert ASTTransformerContext.get_pos_info.__module__ == runtime.__name__
    x = ti.field(ti.f64, 4)

    @ti.kernel
    def broken():
        for i in x:
            x[i] = undefined_name_here * 2.0   # noqa: F821 - the error under test

    try:
        broken()
    except Exception as e:   # noqa: BLE001 - Taichi raises its own compilation error types
        msg = str(e)
    else:
        raise AssertionError("the kernel compiled")
    assert "test_compile_modes.py" in msg and "undefined_name_here * 2.0" in msg, msg
    assert "line " in msg and "in broken" in msg, msg
