"""Shared fixtures for the test suite.

Taichi may be initialised only through `ssf_taichi.runtime.init`, and a re-init invalidates every
field. So each test module that needs Taichi requests the module-scoped `ti_cpu` fixture: one
init per module, and no test keeps a field (or a Simulation) beyond its module.
"""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def ti_cpu():
    """Fresh CPU / float64 Taichi runtime for the requesting module."""
    from ssf_taichi import runtime

    runtime.init("cpu", "f64")
    yield runtime.current()


@pytest.fixture(scope="session")
def ssf_cache(tmp_path_factory):
    """Private settled-bed cache folder for the session (pass as env SSF_CACHE), so tests neither
    read nor pollute the user's ~/.cache/ssf_taichi."""
    return tmp_path_factory.mktemp("ssf_cache")
