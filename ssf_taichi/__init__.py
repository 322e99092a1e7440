"""ssf_taichi: Taichi discrete-particle simulator for mixed solid-state fermentation.

Import order: call `ssf_taichi.runtime.init(...)` before building a `Simulation`; no Taichi field
is created at import time.
"""
__version__ = "0.1.0"
