"""Two-phase model of a static (unmixed) bed during growth: Darcy gas flow on a grid over the
drum cross-section, gas/particle heat and water exchange, fungal growth (thesis ch. 7;
docs/model.md section 8).

  params.py   parameters (SI) and Decisions: gas grid, aeration schedule, growth kinetics,
  grid.py     the M x M gas grid classified from particle positions (bed / headspace / outside),
  darcy.py    the pressure field (Taichi Jacobi, algebraic multigrid, direct) and cell flows,
  solver.py   Taichi kernels: particle and gas balances, adaptive midpoint RK2, quasi-steady gas,
  module.py   `TwoPhaseModule`, the PhysicsModule a scene opts into (scenes/ssf_drum.py),
  appendix.py the closed-form water balance of the ch. 6 appendix.
"""
