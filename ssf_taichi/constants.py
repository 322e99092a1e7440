"""Physical and model constants used in more than one place (SI units; docs/model.md).

(This file is shared: add constants, do not remove INERTIA_FACTOR.)
"""

#: moment of inertia of a solid sphere, I = INERTIA_FACTOR m r^2 (docs/model.md section 1.3)
INERTIA_FACTOR = 0.4

#: gravitational acceleration, m/s^2 (docs/model.md section 1.1; the thesis gives no value)
GRAVITY = 9.81

#: entropy of mixing at which a bed counts as completely mixed (docs/model.md section 3.1;
#: thesis ch. 2, "based on visual observations")
MIXED_ENTROPY = 0.9

#: packing fractions used to estimate a grain count (or a bed size) where the thesis lists no
#: count (docs/model.md section 2.5, a Decision): area fraction of a random close packing of
#: discs in 2D, volume fraction of a loose random sphere packing in 3D. The thesis' own counts
#: correspond to 0.91 (2D) and 0.63 (3D).
PACKING_2D = 0.82
PACKING_3D = 0.6

#: particle counts of the thesis' 2D drum (docs/model.md section 2.5, Table 2.2), keyed by
#: (drum diameter m, fill level): Figs. 2.5 and 2.10, used again in ch. 5 and 6. The 0.148 m
#: drum's count also serves D = 0.15 m.
THESIS_N_DRUM2D = {(0.3, 0.2): 682, (0.3, 0.33): 1137, (0.3, 0.4): 1364, (0.148, 0.33): 277,
                   (0.15, 0.33): 277, (1.0, 0.33): 12634}
#: grains in the thesis' 3D drum, D 0.3 m, L 0.2 m, fill 0.25 (docs/model.md section 2.5; ch. 3)
THESIS_N_DRUM3D = 36000
#: grains in the conical helical mixer, 960 g (docs/model.md sections 2.5 and 9; ch. 4)
THESIS_N_MIXER = {"wheat": 13248, "pea": 1864}
#: geometry particles of the helical blade, keyed by blade width in m (docs/model.md section 9)
THESIS_N_BLADE = {0.010: 8230, 0.020: 16230}
#: grains in the sprayed 28 L drum experiment, keyed by fill level; the 2D spray rate is the
#: experimental one x N_model / N_experiment (docs/model.md sections 2.5 and 6.4; ch. 5)
THESIS_N_SPRAY_EXPERIMENT = {0.33: 86051, 0.4: 102985}
#: hyphal bonds created in the 2D bed of 1137 grains (docs/model.md section 7; ch. 6)
THESIS_N_BONDS_2D = 3077


def thesis_n_drum2d(diameter_m: float, fill: float) -> int | None:
    """The thesis' grain count for a 2D drum of this diameter (m) and fill level, or None where
    the thesis lists none (docs/model.md section 2.5)."""
    for (D, eps), n in THESIS_N_DRUM2D.items():
        if abs(D - diameter_m) < 1e-9 and abs(eps - fill) < 1e-9:
            return n
    return None

#: Verlet-list skin as a fraction of the largest grain diameter (docs/model.md section 1.5); the
#: default grid cell is a diameter plus this skin (benchmarks/dem_throughput.py --skin)
SKIN_FRACTION = 0.15
