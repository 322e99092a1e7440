"""Shared fixtures for the test suite.

Taichi may be initialised only through `ssf_taichi.runtime.init`, and a re-init invalidates every
field. So each test that needs Taichi requests the `ti_cpu` fixture: one init per test (0.13 s),
and no test keeps a field (or a Simulation) beyond itself. A fresh init numbers a test's fields
from the start again, so a configuration that an earlier test compiled is read from Taichi's
offline cache instead of being compiled a second time.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

# Kernel compilation, not running, is most of this suite's time (a cold run of tests/test_reorder.py:
# 104 s, of which 80 s compiling 523 kernels; 25 s with every kernel in Taichi's offline cache).
# Tests therefore compile with LLVM's lowest level and without Taichi's IR optimisations (same
# module: 45 s cold); scenes, benchmarks and README command 1 keep Taichi's defaults, and
# tests/test_compile_modes.py checks that a run gives the same result under both.
os.environ.setdefault("TI_OPT_LEVEL", "0")
os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")
# Taichi's compiler builds a wrapped source excerpt for every statement it compiles (only an
# error message would show it): one line instead (ssf_taichi.runtime.short_source_info).
os.environ.setdefault("SSF_SHORT_SOURCE_INFO", "1")
# One cold run of the suite writes 426 MB of kernels; Taichi's offline cache keeps 100 MB by
# default and evicts the least recently used, so configurations that several tests (and the
# workers) share were compiled again. Bytes, below 2**31.
os.environ.setdefault("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", str(2_000_000_000))


@pytest.fixture
def ti_cpu():
    """Fresh CPU / float64 Taichi runtime for the requesting test."""
    from ssf_taichi import runtime

    runtime.init("cpu", "f64")
    yield runtime.current()


@pytest.fixture(scope="session")
def ssf_cache(tmp_path_factory):
    """Private settled-bed cache folder for the session (pass as env SSF_CACHE), so tests neither
    read nor pollute the user's ~/.cache/ssf_taichi."""
    return tmp_path_factory.mktemp("ssf_cache")




@pytest.fixture
def xvfb_display():
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb not installed (apt-get install xvfb)")
    for n in range(99, 120):
        if not os.path.exists(f"/tmp/.X{n}-lock") and not os.path.exists(f"/tmp/.X11-unix/X{n}"):
            break
    else:
        pytest.skip("no free X display number in :99-:119")
    proc = subprocess.Popen([exe, f":{n}", "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sock = Path(f"/tmp/.X11-unix/X{n}")
    for _ in range(100):
        if sock.exists() or proc.poll() is not None:
            break
        time.sleep(0.05)
    if not sock.exists():
        proc.kill()
        proc.wait()
        pytest.skip(f"Xvfb :{n} could not be started")
    try:
        yield f":{n}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
