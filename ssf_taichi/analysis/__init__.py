"""Post-processing of particle snapshots: mixing entropy, drum geometry, axial dispersion.

Pure numpy/scipy (no taichi import), so analysis runs and is tested without a device. Inputs are
host arrays copied out of the simulation state (positions in m, colour tags 0/1); nothing here
writes back. Modules: :mod:`.entropy` (Eq. 2.5/2.6, 3.11, 4.7), :mod:`.drum` (ch. 2 Appendix,
Eq. A1-A4, Froude number), :mod:`.surface` (dynamic surface angle of a 2D bed), :mod:`.moisture` (moisture gradients, ch. 5), :mod:`.axial` (ch. 3, Eq. 3.10 and its extrapolation),
:mod:`.packing` (lattice order of a 3D bed), :mod:`.kinematics` (how far a 3D bed turns with the drum).
"""

from .axial import (
    DEFAULT_N_SLICES,
    axial_entropy,
    axial_profile,
    dispersion_by_rotation,
    fit_dispersion,
    hogg_profile,
    rotations_to_mixed,
)
from .drum import bed_height, fill_angle, froude, top_area_volume_ratio
from .entropy import (entropy_3d_slices, entropy_cell_size_2d, entropy_of_mixing, entropy_plateau, mixing_time,
                      random_mixture_entropy)
from .kinematics import rate_profile
from .moisture import gradient_gone_time, gradient_index, sampling_scatter, slope_ratio
from .packing import packing_order
from .surface import surface_angle, surface_points

__all__ = [
    "entropy_of_mixing",
    "entropy_cell_size_2d",
    "entropy_3d_slices",
    "mixing_time",
    "entropy_plateau",
    "random_mixture_entropy",
    "fill_angle",
    "top_area_volume_ratio",
    "froude",
    "bed_height",
    "axial_profile",
    "hogg_profile",
    "fit_dispersion",
    "dispersion_by_rotation",
    "axial_entropy",
    "rotations_to_mixed",
    "DEFAULT_N_SLICES",
    "surface_angle",
    "gradient_index",
    "sampling_scatter",
    "gradient_gone_time",
    "slope_ratio",
    "surface_points",
    "packing_order",
    "rate_profile",
]
