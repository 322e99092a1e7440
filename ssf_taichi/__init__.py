"""ssf_taichi: Taichi discrete-particle simulator for mixed solid-state fermentation.

Python API (the scenes use the same):

    from ssf_taichi import runtime, ModelBuilder, Simulation, WHEAT, DrumMantle, Rotation
    runtime.init("cpu", "f64")                 # before any simulation is built
    b = ModelBuilder(2, WHEAT)
    b.add_wall(DrumMantle(0.15, Rotation((0.0, 0.0), omega=0.52)))
    b.add_grains(x)                            # (N, 2) positions in m, (x, z) with z up
    sim = Simulation(b.finalize())             # default dt from the contact time and limits
    sim.advance(1000); state = sim.state()     # numpy arrays: x, v, radius, tag, ...

No Taichi field is created at import time.
"""
__version__ = "0.1.0"

from . import runtime  # noqa: E402
from .material import PEA, WHEAT, Material, time_step_limits  # noqa: E402
from .model import Model, ModelBuilder  # noqa: E402
from .walls import DrumMantle, Plane, Rotation  # noqa: E402


def __getattr__(name):
    # the engine pulls in every kernel definition: import it on first use
    if name == "Simulation":
        from .engine import Simulation
        return Simulation
    raise AttributeError(name)


__all__ = ["runtime", "Material", "WHEAT", "PEA", "time_step_limits", "Model", "ModelBuilder",
           "DrumMantle", "Plane", "Rotation", "Simulation"]
