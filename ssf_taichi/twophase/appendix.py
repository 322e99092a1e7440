"""Closed-form water balance of the thesis' ch. 6 appendix: the bed's moisture and water
activity after a cumulative oxygen uptake, when evaporation removes all metabolic heat
(Eqs. A1-A5; docs/model.md section 8.6).

Contract: `evaporative_water(dO2_mol_per_kg_idm, ...)` returns a dict with the evaporated water
dW_ev, the net water change dW and the dry-matter change dSDM (kg per kg initial dry matter),
the moisture x_ws (kg water / kg dry matter) and the water activity a_w (Eq. A5). The thesis
quotes x_ws = 0.578 and a_w = 0.982 at 1.2e-3 mol O2 per g IDM (= 1.2 mol/kg); its own
constants (below, Eq. A2 with MW_x = 25 g/Cmol, x_wx = 2) give 0.581 (0.5 % above; the printed
value is not reproduced exactly) and a_w = 0.982.
"""


def water_activity_a5(x_ws: float) -> float:
    """Water activity of wheat at moisture x_ws (kg W / kg DM), Eq. A5 (Nagel et al. 2001a)."""
    return -2.917 + 3.919 / (1.0 + (x_ws / 0.0344) ** -1.861)


def evaporative_water(dO2_mol_per_kg_idm: float, x_ws_initial: float = 0.8, dh_o_J_mol: float = 4.5e5,
                      dh_w_J_kg: float = 2.5e6, MW_x: float = 25e-3, x_wx: float = 2.0, Y_xo: float = 1.16,
                      MW_w: float = 18e-3, Y_wo: float = 1.22, Y_so: float = 1.46, Y_hyd: float = 3e-3,
                      MW_s: float = 30e-3, Y_no: float = 0.76, MW_n: float = 27.63e-3) -> dict:
    """Eqs. A1-A4 for a cumulative uptake dO2 (mol O2 per kg initial dry matter)."""
    o = float(dO2_mol_per_kg_idm)
    dW_ev = -o * dh_o_J_mol / dh_w_J_kg                          # A1
    dW = dW_ev - o * Y_xo * MW_x * x_wx + o * Y_wo * MW_w - o * Y_so * Y_hyd   # A2
    dSDM = -o * Y_so * MW_s - o * Y_no * MW_n                    # A3
    x_ws = (x_ws_initial + dW) / (1.0 + dSDM)                    # A4
    return dict(dW_ev=dW_ev, dW=dW, dSDM=dSDM, x_ws=x_ws, a_w=water_activity_a5(x_ws))
