#!/usr/bin/env python
"""Mutation check of the physics: a wrong sign or a swapped parameter in any physics term must
make the fast test suite fail.

What it does
  MUTANTS below is a hand-written table of small, deliberate bugs in the physics ("mutants"):
  (id, file, original snippet, mutated snippet, what it breaks). For each mutant the script
    1. checks that the original snippet occurs EXACTLY ONCE in its file (else the mutant is an
       error: the table must be kept in step with the code, see "Maintenance"), and that the
       mutated file still compiles,
    2. copies a snapshot of the working tree (without .git, .venv, outputs, caches) into a private
       temporary folder, applies the mutant there and runs the fast suite in that copy:
         <venv python> -m pytest -x -q -p no:cacheprovider <physics-heavy test files> <the rest>
       with cwd = the copy and PYTHONPATH = the copy (so the copy's `ssf_taichi` and `scenes` are
       imported, not the editable install; verified before anything runs), a private settled-bed
       cache (SSF_CACHE) and a Taichi kernel cache of its own (TI_OFFLINE_CACHE_FILE_PATH),
    3. records the outcome: `killed` (pytest exit 1: a test failed; the first failing test is
       recorded), `survived` (exit 0: no test noticed the bug), `error` (exit 2-5: the mutant is
       not valid code or broke collection, or its snippet is missing/ambiguous: fix the table),
       `timeout` (ran longer than --timeout). A hard crash of the test process (killed by a
       signal) counts as killed ("crash").
  Before the mutants the unmutated snapshot runs once (the baseline); it must pass, else the
  check aborts (exit 2). The snapshot is taken once at the start, so colleagues' edits during the
  run do not leak into it.

How to run
  python tools/mutation_check.py                    # everything (baseline + every mutant)
  python tools/mutation_check.py --list             # the table, with the snippet check
  python tools/mutation_check.py --only contact.normal_spring_sign walls.mantle_normal_outward
  options: --jobs N (mutants in parallel, default 1: the reference machine has 2 cores),
           --timeout S (per suite run, default 1800 s), --keep (keep the temporary copies and
           logs), --json OUT (machine-readable results), --skip-baseline (only with --only, for
           quick iterations on one mutant), --retries N / --retry-wait S (re-snapshot and retry
           a failing baseline, e.g. while a colleague is in the middle of an edit).
  Output: one line per mutant as it finishes, then a table (id, file, status, killing test,
  seconds) and the line `mutants: K killed, S survived, E errors, T timeouts of N`.
  Exit status 0 only if every mutant was killed and every snippet was found exactly once.

How long it takes
  Measured (83 mutants, --jobs 1, 2 CPU cores shared with other work, Taichi CPU backend): 31
  and 39 min in all. The baseline is one full fast-suite run (2.5-4 min with a warm kernel
  cache, 6-8 min cold or loaded); a killed mutant costs its Taichi compilation plus the tests up
  to the first failure, 3-70 s (median 6 s: the physics-heavy test files run first, the tests of
  the mutated module before them); a survivor costs a full suite run (2-5 min).
  Since the suite grew to 560+ tests (light compiles, tests/conftest.py), one serial run of it
  takes longer than the 900 s this script first allowed: `reorder.inverse_mapping`, killed only
  by tests/test_reorder.py, timed out at 900 s with a kernel cache still filling (killed in
  302 s once that file ran early). Hence the 1800 s default.

Policy
  Run this check, and keep it green (every mutant killed), before closing any change to the
  physics (contact laws, force terms, walls, motions, integrators, state, neighbour lists,
  modules). A survivor is a physics term the tests do not pin down: add the test that kills it,
  do not delete the mutant. When a new physics module or force term lands, add its mutants here
  (signs, swapped parameters, wrong coupling direction, a dropped factor) in the same change.

Maintenance
  A mutant's original snippet must occur exactly once in its file; when code moves, the script
  fails loudly ("missing" / "ambiguous") and the snippet must be updated (widen it with a
  neighbouring line to make it unique). A mutant must be real physics: not semantically
  equivalent to the original (its description says why it is not).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: physics-heavy, fast test files: run first so that most mutants die early
FAST_TESTS = ("tests/test_forces_motion.py", "tests/test_contact.py", "tests/test_walls.py",
              "tests/test_grid.py", "tests/test_heat.py", "tests/test_water.py",
              "tests/test_engine_design.py", "tests/test_bonds.py", "tests/test_mixer.py",
              "tests/test_twophase.py", "tests/test_darcy.py")
#: test files run before FAST_TESTS for a mutant of a given source file (only a speed-up)
FIRST_TESTS = {
    "ssf_taichi/modules/heat.py": ("tests/test_heat.py",),
    "ssf_taichi/modules/water.py": ("tests/test_water.py",),
    "ssf_taichi/modules/spray.py": ("tests/test_water.py",),
    "ssf_taichi/modules/bonds.py": ("tests/test_bonds.py",),
    "ssf_taichi/analysis/aggregates.py": ("tests/test_bonds.py",),
    "scenes/bonds2d.py": ("tests/test_bonds.py",),
    "ssf_taichi/mixer.py": ("tests/test_mixer.py",),
    "ssf_taichi/analysis/pept.py": ("tests/test_mixer.py",),
    "ssf_taichi/grid.py": ("tests/test_list_repair.py", "tests/test_grid.py"),
    "ssf_taichi/neighbours.py": ("tests/test_list_repair.py", "tests/test_engine_design.py",
                                 "tests/test_grid.py"),
    "ssf_taichi/engine.py": ("tests/test_engine_design.py", "tests/test_list_repair.py",
                             "tests/test_reorder.py"),   # the host reads of a reordered bed
    "ssf_taichi/forces.py": ("tests/test_forces_motion.py", "tests/test_engine_design.py"),
    "ssf_taichi/twophase/solver.py": ("tests/test_twophase.py",),
    "ssf_taichi/twophase/grid.py": ("tests/test_twophase.py",),
    "ssf_taichi/twophase/params.py": ("tests/test_twophase.py",),
    "ssf_taichi/twophase/module.py": ("tests/test_twophase.py",),
    "ssf_taichi/twophase/darcy.py": ("tests/test_darcy.py",),
    "ssf_taichi/analysis/surface.py": ("tests/test_surface.py",),
    "ssf_taichi/analysis/moisture.py": ("tests/test_moisture_metrics.py",),
    "ssf_taichi/reorder.py": ("tests/test_reorder.py",),
    "ssf_taichi/state.py": ("tests/test_reorder.py",),
    "ssf_taichi/modules/sampling.py": ("tests/test_readouts.py", "tests/test_moisture_metrics.py",
                                       "tests/test_water.py"),
    "ssf_taichi/fill.py": ("tests/test_drum3d_options.py",),
    "ssf_taichi/analysis/packing.py": ("tests/test_drum3d_options.py",),
    "ssf_taichi/analysis/kinematics.py": ("tests/test_drum3d_options.py",),
    "ssf_taichi/drums.py": ("tests/test_drum3d_options.py",),
    "ssf_taichi/analysis_run.py": ("tests/test_readouts.py", "tests/test_drum3d_options.py"),
    "ssf_taichi/analysis/entropy.py": ("tests/test_readouts.py", "tests/test_analysis.py"),
    "ssf_taichi/modules/probe_fit.py": ("tests/test_heat.py",),
    "ssf_taichi/analysis/axial.py": ("tests/test_analysis.py", "tests/test_readouts.py"),
    "ssf_taichi/twophase/appendix.py": ("tests/test_twophase.py",),
}
DEFAULT_TIMEOUT_S = 1800   # above one serial run of the whole suite with a cold kernel cache
#: top-level entries of the repository that are not copied
SKIP_TOP = {".git", ".venv", "outputs", ".pytest_cache", "build"}
#: entries skipped at any depth
SKIP_ANY = ("__pycache__", "*.egg-info", "*.pyc")


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    original: str
    mutated: str
    breaks: str


M = Mutant
C, F, W, MO = "ssf_taichi/contact.py", "ssf_taichi/forces.py", "ssf_taichi/walls.py", "ssf_taichi/motions.py"
I, E, S = "ssf_taichi/integrators.py", "ssf_taichi/engine.py", "ssf_taichi/state.py"
MAT, K, NB = "ssf_taichi/material.py", "ssf_taichi/constants.py", "ssf_taichi/neighbours.py"
H, WA, SP = "ssf_taichi/modules/heat.py", "ssf_taichi/modules/water.py", "ssf_taichi/modules/spray.py"
BO, AG, SB = "ssf_taichi/modules/bonds.py", "ssf_taichi/analysis/aggregates.py", "scenes/bonds2d.py"
MX, PE = "ssf_taichi/mixer.py", "ssf_taichi/analysis/pept.py"
TP, DA = "ssf_taichi/twophase/solver.py", "ssf_taichi/twophase/darcy.py"
TG, TPA, TM = "ssf_taichi/twophase/grid.py", "ssf_taichi/twophase/params.py", "ssf_taichi/twophase/module.py"
SU, MO2, SA = "ssf_taichi/analysis/surface.py", "ssf_taichi/analysis/moisture.py", "ssf_taichi/modules/sampling.py"
FLL, RO = "ssf_taichi/analysis/flowing_layer.py", "ssf_taichi/reorder.py"
FI, PK, KI = "ssf_taichi/fill.py", "ssf_taichi/analysis/packing.py", "ssf_taichi/analysis/kinematics.py"

MUTANTS: tuple[Mutant, ...] = (
    # ---------------------------------------------------------------- normal force (Eq. 2.1)
    M("contact.normal_spring_sign", C,
      "f = k_n * delta - eta_n * v_rel_n",
      "f = -k_n * delta - eta_n * v_rel_n",
      "normal spring attracts instead of repelling (F_n = -k delta - eta v_n): overlapping grains "
      "pull together; differs for every delta > 0"),
    M("contact.normal_dashpot_sign", C,
      "f = k_n * delta - eta_n * v_rel_n",
      "f = k_n * delta + eta_n * v_rel_n",
      "normal dashpot injects energy (restitution > 1) instead of dissipating; differs whenever "
      "v_n != 0 and eta_n > 0"),
    M("forces.normal_kn_eta_swapped", F,
      "self.mat.k_n, self.mat.eta_n,",
      "self.mat.eta_n, self.mat.k_n,",
      "k_n and eta_n swapped in the call of normal_force (stiffness 0.079 N/m, damping 125 kg/s); "
      "k_n != eta_n so the force differs"),
    M("contact.normal_clamp_dropped", C,
      "f = ti.max(f, 0.0)",
      "f = ti.max(f, f)",
      "clamp_normal=True no longer clips the tensile dashpot pull at zero (the clamped law equals "
      "the unclamped one); differs when k delta - eta v_n < 0 (separating contacts)"),
    M("contact.normal_clamp_inverted", C,
      "if ti.static(clamp):",
      "if ti.static(not clamp):",
      "the clamp is applied to the unclamped (thesis) law and not to the clamped one; differs for "
      "every separating contact with a tensile dashpot force"),
    # ---------------------------------------------------------------- tangential law (Eq. 2.4)
    M("contact.coulomb_abs_dropped", C,
      "f_coul = mu * ti.abs(f_n)",
      "f_coul = mu * f_n",
      "Coulomb cap mu F_n without |.|: for a tensile (negative) unclamped F_n the cap is negative, "
      "the Coulomb branch is selected and the friction force points along the slip"),
    M("forces.geometry_grain_mu_ignored", F,
      "                mu = self.mat.mu_pp\n            if ti.static(kind == 0):",
      "                mu = self.mat.mu_pw\n            if ti.static(kind == 0):",
      "geometry_friction='grain' keeps the wall mu_pw on geometry particles"),
    M("forces.geometry_grain_gamma_ignored", F,
      'grain_pair = ti.static(kind == 0 or (self.geometry_term and self.mat.geometry_friction == "grain"))',
      'grain_pair = ti.static(kind == 0)',
      "geometry_friction='grain' keeps the wall gamma_pw on geometry particles"),
    M("forces.geometry_friction_reaches_walls", F,
      'grain_pair = ti.static(kind == 0 or (self.geometry_term and self.mat.geometry_friction == "grain"))',
      'grain_pair = ti.static(kind == 0 or (True and self.mat.geometry_friction == "grain"))',
      "geometry_friction='grain' also gives the analytic walls (the drum mantle) gamma_pp"),
    M("forces.friction_cap_compressive_ignored", F,
      "f_cap = ti.max(fn, 0.0)",
      "f_cap = fn + 0.0",
      "friction_cap='compressive' caps friction at mu |F_n| like the thesis' law: friction still "
      "acts while the contact pulls; differs for every contact with a tensile normal force"),
    M("forces.friction_cap_choice_inverted", F,
      'if ti.static(self.mat.friction_cap == "compressive"):',
      'if ti.static(self.mat.friction_cap != "compressive"):',
      "the compressive cap is applied to the thesis' default ('abs') and not to 'compressive'"),
    M("contact.friction_mu_gamma_swapped", C,
      "f_visc = gamma * speed\n        f_coul = mu * ti.abs(f_n)",
      "f_visc = mu * speed\n        f_coul = gamma * ti.abs(f_n)",
      "mu and gamma swapped between the viscous and the Coulomb branch (mu != gamma in every "
      "material used)"),
    M("contact.viscous_speed_squared", C,
      "f_visc = gamma * speed",
      "f_visc = gamma * speed * speed",
      "viscous branch quadratic in the slip speed instead of linear; differs for |v_t| != 1 m/s"),
    M("contact.branch_selection_inverted", C,
      "if f_coul < f_visc:",
      "if f_coul > f_visc:",
      "regularised Coulomb picks max(gamma|v_t|, mu|F_n|) instead of the min; differs whenever "
      "the two branches differ"),
    M("contact.friction_along_slip", C,
      "f = -mag / speed * v_t",
      "f = mag / speed * v_t",
      "friction force along the slip (accelerates it) instead of opposing it"),
    M("contact.viscous_coefficient_decay", C,
      "g = gamma * (1.0 - ti.exp(-x)) / x",
      "g = gamma * ti.exp(-x)",
      "exponential integrator uses the end-of-step decay factor exp(-x) instead of the step mean "
      "(1 - exp(-x))/x (per-contact path: unequal masses); differs for every x > 0"),
    M("contact.viscous_coefficient_bed_dropped", C,
      "x = bed * gamma * inv_m_t * dt",
      "x = gamma * inv_m_t * dt",
      "bed factor (2 or 2.5) dropped from the per-contact exponential friction rate x; bed != 1"),
    M("contact.viscous_coefficient_small_x", C,
      "g = gamma * (1.0 - 0.5 * x)",
      "g = gamma * (1.0 + 0.5 * x)",
      "wrong sign of the first-order term of (1 - exp(-x))/x for x < 1e-6 (tiny gamma or dt); "
      "relative error x, not zero"),
    M("material.viscous_factor_no_division", MAT,
      "-math.expm1(-x) / x",
      "-math.expm1(-x)",
      "host viscous_factor (uniform-mass path of the exponential friction) returns 1 - exp(-x) "
      "instead of (1 - exp(-x))/x; differs for x != 1"),
    M("engine.gamma_eff_bodies_swapped", E,
      "((mat.gamma_pp, 2), (mat.gamma_pw, 1))",
      "((mat.gamma_pp, 1), (mat.gamma_pw, 2))",
      "uniform-mass exponential friction: a pair counted as one moving body and a wall contact "
      "as two (x wrong by 2 for both)"),
    M("engine.gamma_eff_explicit_swapped", E,
      "g = [mat.gamma_pp, mat.gamma_pw]",
      "g = [mat.gamma_pw, mat.gamma_pp]",
      "explicit friction with uniform masses: grain-grain contacts use gamma_pw and walls gamma_pp "
      "(gamma_pp != gamma_pw)"),
    M("forces.tangential_projection_dropped", F,
      "vt = vrel_t - vrel_t.dot(n) * n",
      "vt = vrel_t",
      "the normal part of the relative velocity is not removed from the slip: friction also acts "
      "along n; differs whenever v_rel . n != 0"),
    # ---------------------------------------------------------------- friction values per contact kind
    M("forces.pair_mu_is_wall_mu", F,
      "im_j = s.inv_mass[j]\n                mu = self.mat.mu_pp",
      "im_j = s.inv_mass[j]\n                mu = self.mat.mu_pw",
      "grain-grain contacts use the wall friction coefficient mu_pw (mu_pp != mu_pw)"),
    M("forces.geometry_mu_is_pair_mu", F,
      "mu = self.mat.mu_pw\n            if ti.static(kind == 1 and self.geometry_term",
      "mu = self.mat.mu_pp\n            if ti.static(kind == 1 and self.geometry_term",
      "grain-geometry contacts (baffles, blades) use the grain-grain mu_pp"),
    M("forces.wall_mu_is_pair_mu", F,
      "return mat.mu_pw if mu is None else mu",
      "return mat.mu_pp if mu is None else mu",
      "analytic-wall contacts use the grain-grain mu_pp"),
    M("forces.plane_own_mu_ignored", F,
      "return mat.mu_pw if mu is None else mu",
      "return mat.mu_pw",
      "a plane's own Coulomb coefficient (drum3d end_plate_friction) is ignored: the plate keeps "
      "mu_pw"),
    M("forces.gamma_pp_pw_swapped", F,
      "gamma = self.mat.gamma_pp if ti.static(grain_pair) else self.mat.gamma_pw",
      "gamma = self.mat.gamma_pw if ti.static(grain_pair) else self.mat.gamma_pp",
      "per-contact friction (unequal masses, exponential): gamma_pp and gamma_pw swapped"),
    M("forces.gamma_eff_index_swapped", F,
      "g = self.sim.gamma_eff[ti.static(0 if grain_pair else 1)]",
      "g = self.sim.gamma_eff[ti.static(1 if grain_pair else 0)]",
      "precomputed friction coefficient (uniform masses or explicit): pairs read the wall value "
      "and walls the pair value"),
    M("forces.gamma_spin_factor_dropped", F,
      "inv_m_t = (self.s.inv_mass[i] + im_j) * ti.static(self.spin_factor)",
      "inv_m_t = self.s.inv_mass[i] + im_j",
      "per-contact exponential friction ignores the rotational inverse mass R^2/I (factor 3.5 "
      "with spin; equivalent only without rotation)"),
    M("material.spin_factor_inverted", MAT,
      "1.0 + (1.0 / INERTIA_FACTOR if self.rotation else 0.0)",
      "1.0 + (INERTIA_FACTOR if self.rotation else 0.0)",
      "tangential inverse mass per 1/m is 1 + I/(m R^2) = 1.4 instead of 1 + m R^2/I = 3.5 with "
      "spin"),
    # ---------------------------------------------------------------- spin velocity and torque
    M("contact.spin_velocity_2d_sign", C,
      "return ti.Vector([-w[0] * r[1], w[0] * r[0]])",
      "return ti.Vector([w[0] * r[1], -w[0] * r[0]])",
      "2D spin velocity clockwise (w x r with the wrong sign); differs for every w != 0"),
    M("contact.spin_velocity_3d_order", C,
      "return w.cross(r)",
      "return r.cross(w)",
      "3D spin velocity r x w = -(w x r)"),
    M("contact.torque_2d_order", C,
      "return ti.Vector([cross2(r, f)])",
      "return ti.Vector([cross2(f, r)])",
      "2D torque f x r = -(r x f)"),
    M("contact.torque_3d_order", C,
      "return r.cross(f)",
      "return f.cross(r)",
      "3D torque f x r = -(r x f)"),
    M("forces.pair_own_spin_sign", F,
      "vrel_t += spin_velocity(self.spin(i), -ri * n)\n                if ti.static(kind == 0):",
      "vrel_t += spin_velocity(self.spin(i), ri * n)\n                if ti.static(kind == 0):",
      "grain i's spin velocity taken at its far side (+r_i n) instead of the contact point "
      "(-r_i n) in grain-grain and grain-geometry contacts"),
    M("forces.pair_partner_spin_sign", F,
      "vrel_t -= spin_velocity(self.spin(j), rj * n)",
      "vrel_t += spin_velocity(self.spin(j), rj * n)",
      "the partner's spin velocity is added to the slip instead of subtracted (v_rel = v_i - v_j "
      "at the contact point)"),
    M("forces.pair_own_torque_sign", F,
      "tqi -= ri * tn",
      "tqi += ri * tn",
      "grain i's torque from a grain-grain contact has the wrong sign (friction spins it up "
      "against the slip)"),
    M("forces.pair_reaction_torque_sign", F,
      "s.tq[j] -= s.radius[j] * tn",
      "s.tq[j] += s.radius[j] * tn",
      "serial kernel: the partner's reaction torque (r_j n) x (-F_t) has the wrong sign"),
    M("forces.pair_gather_torque_sign", F,
      "tqj -= self.ptn[p]",
      "tqj += self.ptn[p]",
      "parallel kernel: the gathered reaction torque has the wrong sign"),
    M("forces.pair_reaction_force_sign", F,
      "s.f[j] -= fc",
      "s.f[j] += fc",
      "serial kernel: the partner receives +F instead of -F (Newton's third law broken)"),
    M("forces.pair_gather_force_sign", F,
      "fj -= self.pf[p]",
      "fj += self.pf[p]",
      "parallel kernel: the gathered reaction force has the wrong sign"),
    M("forces.pair_partner_velocity_sign", F,
      "fc_, ft, visc_, has_t_ = self.law(delta, n, self.vel_n(i) - vj_n",
      "fc_, ft, visc_, has_t_ = self.law(delta, n, self.vel_n(i) + vj_n",
      "normal dashpot sees v_i + v_j instead of the relative velocity v_i - v_j"),
    M("forces.geometry_torque_sign", F,
      "_hit, fc, tn, ovk, v, h = self.body(i, nl.gnbr[i * nl.gcap + k], dt)\n"
      "            fi += fc\n            if ti.static(s.rotation):\n"
      "                tqi -= s.radius[i] * tn",
      "_hit, fc, tn, ovk, v, h = self.body(i, nl.gnbr[i * nl.gcap + k], dt)\n"
      "            fi += fc\n            if ti.static(s.rotation):\n"
      "                tqi += s.radius[i] * tn",
      "torque from grain-geometry friction has the wrong sign"),
    # ---------------------------------------------------------------- walls
    M("forces.wall_velocity_sign", F,
      "vrel_t = self.vel_t(i) - vw",
      "vrel_t = self.vel_t(i) + vw",
      "slip against a moving wall uses v_i + v_wall: the drum wall drags the bed backwards "
      "(differs for every moving wall)"),
    M("forces.wall_normal_flipped", F,
      "fc, ft, visc, has_t = self.law(delta, n, self.vel_n(i) - vw",
      "fc, ft, visc, has_t = self.law(delta, -n, self.vel_n(i) - vw",
      "wall force along -n: the wall pulls the grain into it"),
    M("forces.wall_own_spin_sign", F,
      "vrel_t += spin_velocity(self.spin(i), -ri * n)\n            g = self.gamma_step(1, i, 0.0, dt)",
      "vrel_t -= spin_velocity(self.spin(i), -ri * n)\n            g = self.gamma_step(1, i, 0.0, dt)",
      "a grain's spin enters its slip against a wall with the wrong sign (rolling on the wall "
      "becomes sliding)"),
    M("forces.wall_torque_sign", F,
      "fc, tn, ovk, v, h = self.wall(i, w, t, dt)\n            fi += fc\n"
      "            if ti.static(s.rotation):\n                tqi -= s.radius[i] * tn",
      "fc, tn, ovk, v, h = self.wall(i, w, t, dt)\n            fi += fc\n"
      "            if ti.static(s.rotation):\n                tqi += s.radius[i] * tn",
      "torque from wall friction has the wrong sign"),
    M("walls.plane_gap_sign", W,
      "gap = (x - p).dot(n)",
      "gap = (p - x).dot(n)",
      "plane gap measured against its normal: grains inside the domain overlap the plane"),
    M("walls.plane_velocity_sign", W,
      "if ti.static(self.moving):\n            v = rotation_velocity(self.rotation, x - gap * n)",
      "if ti.static(self.moving):\n            v = -rotation_velocity(self.rotation, x - gap * n)",
      "turning end plates move against their Rotation"),
    M("walls.mantle_normal_outward", W,
      "n = -r / rho",
      "n = r / rho",
      "drum mantle normal points out of the drum: the mantle pushes grains outwards"),
    M("walls.mantle_velocity_sign", W,
      "gap = self.radius - rho\n        v = rotation_velocity(self.rotation, x - gap * n)",
      "gap = self.radius - rho\n        v = -rotation_velocity(self.rotation, x - gap * n)",
      "drum mantle material turns against the drum's Rotation"),
    M("walls.mantle_velocity_at_centre", W,
      "gap = self.radius - rho\n        v = rotation_velocity(self.rotation, x - gap * n)",
      "gap = self.radius - rho\n        v = rotation_velocity(self.rotation, x)",
      "mantle velocity taken at the grain centre (omega rho) instead of the foot point on the wall "
      "(omega R); differs by the factor rho/R != 1"),
    M("walls.rotation_velocity_of_axis", W,
      "return rot.velocity(x, 0.0)",
      "return rot.velocity(ti.Vector(rot.center), 0.0)",
      "rotation_velocity returns the velocity of the axis point (zero): every turning wall acts "
      "as a fixed wall"),
    # ---------------------------------------------------------------- prescribed motions
    M("motions.rotation_angle_sign", MO,
      "th = self.omega * t\n        return ti.Vector([ti.cos(th), ti.sin(th)])",
      "th = -self.omega * t\n        return ti.Vector([ti.cos(th), ti.sin(th)])",
      "device Rotation.pose turns by -omega t: geometry particles turn backwards"),
    M("motions.rotation_rodrigues_cross_order", MO,
      "out = c + r * cs + a.cross(r) * sn + a * r.dot(a) * (1 - cs)",
      "out = c + r * cs + r.cross(a) * sn + a * r.dot(a) * (1 - cs)",
      "3D Rodrigues rotation with r x a: 3D geometry turns backwards about its axis"),
    M("motions.rotation_velocity_2d_sign", MO,
      "v = self.omega * ti.Vector([-r[1], r[0]])",
      "v = self.omega * ti.Vector([r[1], -r[0]])",
      "2D wall velocity clockwise for omega > 0 (device Rotation.velocity)"),
    M("motions.rotation_velocity_3d_order", MO,
      "v = self.omega * ti.Vector(self.axis).cross(r)",
      "v = self.omega * r.cross(ti.Vector(self.axis))",
      "3D wall velocity r x a = -(a x r)"),
    M("engine.geometry_velocity_sign", E,
      "s.v[self.n + g] = (p1 - p0) / dt",
      "s.v[self.n + g] = (p0 - p1) / dt",
      "geometry particles report the opposite of their displacement velocity"),
    M("engine.geometry_position_ahead", E,
      "s.x[self.n + g] = p0",
      "s.x[self.n + g] = p1",
      "geometry particles placed at their position at t + dt instead of t"),
    M("engine.parallel_geometry_lags", E,
      "            self._set_poses(t + dt, dt)\n        for k in range",
      "            self._set_poses(t, dt)\n        for k in range",
      "parallel kernel: geometry moved on to the poses of the step just taken, so it lags the "
      "grains by one step"),
    # ---------------------------------------------------------------- partitioned kernel
    M("engine.partitioned_geometry_lags", E,
      "                            self._set_poses(t + dt, dt)",
      "                            self._set_poses(t, dt)",
      "partitioned kernel: geometry moved on to the poses of the step just taken, so it lags "
      "the grains by one step"),
    M("forces.partition_local_reaction_sign", F,
      "s.f[j] = s.f[j] - fc",
      "s.f[j] = s.f[j] + fc",
      "partitioned kernel: a partner in the same partition receives +F instead of -F"),
    M("forces.partition_local_torque_sign", F,
      "s.tq[j] = s.tq[j] - s.radius[j] * tn",
      "s.tq[j] = s.tq[j] + s.radius[j] * tn",
      "partitioned kernel: a partner in the same partition gets the reaction torque with the "
      "wrong sign"),
    M("forces.ghost_reaction_sign", F,
      "self.gf[q] = self.gf[q] - fc",
      "self.gf[q] = self.gf[q] + fc",
      "partitioned kernel: a partner in a later partition receives +F through the ghost buffer"),
    M("forces.ghost_torque_sign", F,
      "self.gt[q] = self.gt[q] - s.radius[j] * tn",
      "self.gt[q] = self.gt[q] + s.radius[j] * tn",
      "partitioned kernel: the ghost reaction torque has the wrong sign"),
    M("forces.ghost_not_cleared", F,
      "                self.gf[q] = ti.zero(fj)\n",
      "",
      "partitioned kernel: ghost forces are added but never cleared, so every step adds all "
      "earlier ghost reactions again"),
    M("forces.ghost_wrong_partition", F,
      "hi = nl.bounds[h + 1]",
      "hi = nl.bounds[h]",
      "partitioned kernel: every reaction goes to the ghost buffer, and those on grains of "
      "i's own partition are never gathered"),
    M("mixer.blade_takes_grain_radius", MX,
      "b.add_geometry(geom, radius=0.5 * d_b, motion",
      "b.add_geometry(geom, motion",
      "blade, axis and arm particles take the grain radius instead of blade_particle_d / 2 "
      "(peas meet a blade twice as thick)"),
    M("pept.fast_cut_dropped", PE,
      "f_fast = f_blade / FAST_PERIODS if f_blade > 0 else 0.0",
      "f_fast = 0.0",
      "the tracers' z period below a few blade periods is the whole spectrum's peak again (the "
      "slow circulation of a long run)"),
    M("forces.ghost_window_short", F,
      "if j > self.gmax[h]:",
      "if j >= self.gmax[h]:",
      "partitioned kernel: the highest grain that received a ghost reaction is left out of the "
      "gather (and its ghost never cleared)"),
    M("neighbours.partition_home_first", NB,
      "                    self.home[i] = p",
      "                    self.home[i] = 0",
      "partitioned kernel: every grain is recorded in partition 0, so ghost reactions are "
      "written for and gathered by the wrong partition"),
    M("engine.partition_barrier_missing", E,
      "                    self._barrier()\n                    if self._stall[None]:\n",
      "                    if self._stall[None]:\n",
      "partitioned kernel: no barrier between the forces and the kick-drift, so a partition "
      "moves its grains while another still reads them (and gathers ghosts not yet written)"),
    # ---------------------------------------------------------------- reordering by cell
    M("reorder.spin_left_behind", S,
      '"v_est", "w", "tq", "w_est", "inv_inertia")]',
      '"v_est", "tq", "w_est", "inv_inertia")]',
      "reordering moves every per-grain field but the spins, so grains swap spins"),
    M("reorder.inverse_mapping", E,
      "        out[self.order] = a\n",
      "        out[:] = a[self.order]\n",
      "host reads map memory slots to grain ids with the forward permutation instead of its "
      "inverse, so state() returns grains under the wrong ids"),
    M("reorder.gain_inverted", E,
      "if not now > REORDER_GAIN * best:",
      "if not now < REORDER_GAIN * best:",
      "the periodic check reorders beds that are already local and keeps scattered ones"),
    M("reorder.fields_not_moved", RO,
      "        a[:n] = a[:n][perm]",
      "        a[:n] = a[:n][np.sort(perm)]",
      "the order is recorded but the fields stay where they were, so every grain takes another "
      "grain's id"),
    # ---------------------------------------------------------------- integrator and gravity
    M("integrators.kick_sign", I,
      "vn = s.v[i] + a * dt",
      "vn = s.v[i] - a * dt",
      "leap-frog velocity update subtracts F/m dt"),
    M("integrators.drift_old_velocity", I,
      "s.v[i] = vn\n        xn = s.x[i] + vn * dt",
      "xn = s.x[i] + s.v[i] * dt\n        s.v[i] = vn",
      "position advanced with the old v(t - dt/2) (explicit Euler) instead of v(t + dt/2); not "
      "equivalent because s.v[i] is read before it is overwritten"),
    M("integrators.spin_sign", I,
      "wn = s.w[i] + al * dt",
      "wn = s.w[i] - al * dt",
      "spin update subtracts the angular acceleration"),
    M("integrators.spin_uses_inverse_mass", I,
      "al = s.tq[i] * s.inv_inertia[i]",
      "al = s.tq[i] * s.inv_mass[i]",
      "angular acceleration tq/m instead of tq/I (inverse mass and inverse inertia swapped)"),
    M("integrators.v_est_sign", I,
      "s.v_est[i] = vn + 0.5 * dt * a",
      "s.v_est[i] = vn - 0.5 * dt * a",
      "predicted dashpot velocity v(t+dt/2) - a dt/2 (= v(t), one step late) instead of "
      "v(t+dt/2) + a dt/2"),
    M("integrators.w_est_not_predicted", I,
      "s.w_est[i] = wn + 0.5 * dt * al",
      "s.w_est[i] = wn",
      "'predicted_all': the spin estimate is the lagged half-step spin (no a dt/2 correction)"),
    M("engine.gravity_times_inverse_mass", E,
      "ti.Vector(self.model.gravity, dt=self.real) / s.inv_mass[i]",
      "ti.Vector(self.model.gravity, dt=self.real) * s.inv_mass[i]",
      "gravity force g/m instead of m g"),
    M("engine.gravity_sign", E,
      "s.f[i] = ti.Vector(self.model.gravity, dt=self.real) / s.inv_mass[i]",
      "s.f[i] = -ti.Vector(self.model.gravity, dt=self.real) / s.inv_mass[i]",
      "gravity points up"),
    # ---------------------------------------------------------------- inertia
    M("state.inverse_inertia_factor", S,
      "ii[:n] = 1.0 / (INERTIA_FACTOR * mass * radius ** 2)",
      "ii[:n] = INERTIA_FACTOR / (mass * radius ** 2)",
      "inverse inertia 0.4/(m r^2) instead of 1/(0.4 m r^2) (factor 6.25)"),
    M("constants.inertia_factor_disc", K,
      "INERTIA_FACTOR = 0.4",
      "INERTIA_FACTOR = 0.5",
      "moment of inertia of a disc/cylinder (m r^2 / 2) instead of a solid sphere (2/5 m r^2)"),
    # ---------------------------------------------------------------- Verlet list
    M("neighbours.skin_criterion_full_skin", NB,
      "(0.5 * self.skin) ** 2",
      "(1.0 * self.skin) ** 2",
      "rebuild only after a particle moved a whole skin: two grains can approach by 2 skin between "
      "builds and a contact is missed"),
    M("neighbours.cutoff_no_skin", NB,
      "if j > i:\n            cut = s.radius[i] + s.radius[j] + self.skin",
      "if j > i:\n            cut = s.radius[i] + s.radius[j]",
      "forward list cut-off without the skin: pairs that come into contact between builds are "
      "missing"),
    M("neighbours.reverse_cutoff_no_skin", NB,
      "if i < j:\n            cut = s.radius[i] + s.radius[j] + self.skin",
      "if i < j:\n            cut = s.radius[i] + s.radius[j]",
      "parallel kernel: the reverse list omits pairs within the skin, so their reaction is lost "
      "once they touch"),
    M("neighbours.repair_reach_half_skin", NB,
      "REPAIR_REACH = 1.5",
      "REPAIR_REACH = 0.5",
      "a repaired grain's list reaches only skin / 2 beyond contact, while it and a partner may "
      "approach by 1.5 skin before the next build: contacts are missed"),
    M("neighbours.repair_no_lower_partner", NB,
      "                if found == 0:\n",
      "                if found == 2:\n",
      "a repaired grain p is not added to the lists of its partners j < p: a pair it moved into "
      "is missing"),
    M("neighbours.repair_skips_geometry", NB,
      "                            if j >= s.n:\n                                self._repair_pair(p, j)",
      "                            if j >= s.n:\n                                pass",
      "a repaired grain's geometry list is emptied and not refilled: it passes through blades "
      "and baffles until the next full build"),
    M("neighbours.repair_skips_escaped", NB,
      "                if q != p:\n                    self._repair_pair(p, q)",
      "                if q < 0:\n                    self._repair_pair(p, q)",
      "grains repaired earlier (their grid cells stale) are not searched: two escaped grains that "
      "meet are not in any list"),
    M("neighbours.pending_reset_in_loop", NB,
      "                self.escaped[self.esc[e]] = 0\n        if active:\n",
      "                self.escaped[self.esc[e]] = 0\n            self.pending[None] = 0\n        if active:\n",
      "the build's reset of the repair flag back in a loop: Taichi then drops the repair's own "
      "reset in a kernel that repairs and builds, and each check or host rebuild leaves a "
      "repair pending"),
    M("neighbours.mover_not_bucketed", NB,
      "self.mv[b * self.esc_cap + c] = i",
      "self.mv[b * self.esc_cap + c] = b",
      "a grain past skin / 2 asks for a repair but its bucket records another grain: the repair "
      "skips it and its new pairs go missing"),
    M("neighbours.buckets_not_emptied", NB,
      "                    self.n_mv[b] = 0\n                self.pending[None] = 0",
      "                self.pending[None] = 0",
      "a repair leaves its buckets full: they fill up with grains already repaired and every "
      "list is rebuilt far more often"),
    M("engine.check_rebuilds_lists", E,
      "        self._maintain_lists()\n        step, t = self.step_count, self.t",
      "        self.refresh()\n        step, t = self.step_count, self.t",
      "the guards' check rebuilds every list again: a build per check, and a checked run no "
      "longer follows an unchecked one bit for bit"),
    M("engine.guards_skip_recount", E,
      "        self._upkeep(self.dt)\n        self._recount_kernel()",
      "        self._upkeep(self.dt)",
      "the guards read the grid flags of the last build only: a crowd of repaired grains or a "
      "grain in the grid's margin goes unreported until the next build"),
    M("grid.recount_capacity_off_by_one", "ssf_taichi/grid.py",
      "if ti.atomic_add(self.fill[f], 1) == self.capacity:",
      "if ti.atomic_add(self.fill[f], 1) == self.capacity + 1:",
      "the recount lets a cell hold one particle more than its capacity"),
    M("grid.recount_capacity_early", "ssf_taichi/grid.py",
      "if ti.atomic_add(self.fill[f], 1) == self.capacity:",
      "if ti.atomic_add(self.fill[f], 1) == self.capacity - 1:",
      "the recount refuses a cell that holds exactly its capacity"),
    M("neighbours.slot_padded", NB,
      "return self.off[i] + k",
      "return i * self.cap + k",
      "parallel kernel: pair forces stored at padded slots while the reverse list holds compact "
      "ones, so reactions are gathered from the wrong pairs"),
    # ---------------------------------------------------------------- heat
    M("heat.alpha_slope_sign", H,
      "ti.f64(self._a0) + ti.f64(self._slope) *",
      "ti.f64(self._a0) - ti.f64(self._slope) *",
      "device alpha(T) decreases with temperature (slope sign) in the kernel"),
    M("heat.alpha_slope_sign_host", H,
      "self.alpha0_per_s + self.alpha_slope_per_s_K * dT",
      "self.alpha0_per_s - self.alpha_slope_per_s_K * dT",
      "host HeatParams.alpha (Table 5.1 law, a-priori stability bound) with the slope sign "
      "reversed"),
    M("heat.alpha_own_temperature", H,
      "(0.5 * (Ti + Tj) - ti.f64(self._ref))",
      "(Ti - ti.f64(self._ref))",
      "alpha of a pair evaluated at T_i instead of the pair mean: asymmetric, not conservative "
      "(differs whenever T_i != T_j and slope != 0)"),
    M("heat.exchange_sign", H,
      "flux = a * (self.T[j] - self.T[i]) * dt",
      "flux = a * (self.T[i] - self.T[j]) * dt",
      "heat flows from cold to hot grains"),
    M("heat.exchange_not_conservative", H,
      "self.dT[j] -= flux",
      "self.dT[j] += flux",
      "the partner gains the same heat as grain i instead of losing it"),
    M("heat.wall_exchange_sign", H,
      "flux = aw * (Tw - self.T[i]) * dt",
      "flux = aw * (self.T[i] - Tw) * dt",
      "the wall heats grains that are hotter than it (flux sign)"),
    M("heat.wall_coefficient_is_contact", H,
      "aw = ti.f64(self._aw)",
      "aw = ti.f64(self._a0)",
      "wall exchange uses the contact alpha0 instead of alpha_wall (0.0113 vs 0.003 1/s)"),
    M("heat.source_sign", H,
      "self.T[i] += self.dT[i] + self.src[i] * dt",
      "self.T[i] += self.dT[i] - self.src[i] * dt",
      "prescribed heating (needle-probe pen) cools"),
    # ---------------------------------------------------------------- water and spray
    M("water.absorption_rate_no_dt", WA,
      "a = ti.min(vf, kabs * dt)",
      "a = ti.min(vf, kabs)",
      "absorption beyond V_abs0 of k_abs per step instead of k_abs dt_w (a rate); equal only at "
      "dt_w = 1 s"),
    M("water.pore_fill_removes_V0", WA,
      "vf -= V0 - va",
      "vf -= V0",
      "filling the pores removes V_abs0 from the free water instead of the missing V_abs0 - v_abs "
      "(water destroyed when v_abs > 0)"),
    M("water.fill_direction_swapped", WA,
      "self.recv[j] += a\n            self.given[i] += a",
      "self.recv[i] += a\n            self.given[j] += a",
      "FILL transfer runs from receiver to donor"),
    M("water.share_direction_swapped", WA,
      "self.dfree[j] += self.share[i]\n            self.dfree[i] += self.share[j]",
      "self.dfree[j] += self.share[j]\n            self.dfree[i] += self.share[i]",
      "each grain receives its own share back instead of its neighbour's (no net sharing)"),
    M("water.wall_grains_pass_water", WA,
      "self.F[i] = vf if self.is_wall[i] == 0 else 0.0",
      "self.F[i] = vf",
      "grains touching a wall pass their free water on (the thesis' no-pass rule dropped)"),
    M("water.share_excludes_donor", WA,
      "s = ti.f64(self._f) * rest / (self.nb[i] + 1)",
      "s = ti.f64(self._f) * rest / self.nb[i]",
      "equal sharing among the nb neighbours only (donor keeps nothing) instead of nb + 1 grains"),
    M("spray.volume_ignores_window", SP,
      "return self.rate_m3_s * max(0.0, min(t1, self.t_off_s) - max(t0, self.t_on_s))",
      "return self.rate_m3_s * max(0.0, t1 - t0)",
      "sprayed volume ignores the spraying window [t_on, t_off)"),
    M("spray.wall_share_swapped", SP,
      "out += (1.0 - f_wall) * vol * w",
      "out += f_wall * vol * w",
      "the surface receives the wall share: deposited volume != sprayed volume (wall_fraction != 0.5)"),
    M("spray.upper_half_inverted", SP,
      "use &= pts[:, 1] >= np.median(z)",
      "use &= pts[:, 1] <= np.median(z)",
      "nozzles wet the lower instead of the upper half of the exposed surface"),
    # ---------------------------------------------------------------- hyphal bonds
    M("bonds.repulsive", BO,
      "                    s.f[ij[0]] -= fb\n                    s.f[ij[1]] += fb",
      "                    s.f[ij[0]] += fb\n                    s.f[ij[1]] -= fb",
      "the bond pushes its grains apart instead of pulling them together"),
    M("bonds.reaction_sign", BO,
      "                    s.f[ij[1]] += fb",
      "                    s.f[ij[1]] -= fb",
      "the partner feels the same force as the grain instead of the reaction: momentum not conserved"),
    M("bonds.constant_force", BO,
      "fb = (kr[0] * (dist - rs) / dist) * dx",
      "fb = (kr[0] * g / dist) * dx",
      "the bond force is F_t at every gap instead of growing linearly from 0 to F_t"),
    M("bonds.break_at_twice_the_gap", BO,
      "                if d2 > (rs + g) * (rs + g):",
      "                if d2 > (rs + 2 * g) * (rs + 2 * g):",
      "bonds break at twice the bond gap"),
    M("bonds.pulls_in_overlap", BO,
      "                elif d2 > rs * rs:",
      "                else:",
      "the bond law also acts when the grains overlap (there only the contact law acts)"),
    M("bonds.gap_one_radius", BO,
      "kr[:k, 1] = radius[i] + radius[j]",
      "kr[:k, 1] = 2 * radius[i]",
      "gap from the first grain's radius only (wrong for unequal grains)"),
    M("bonds.reform", BO,
      "                    self.kr[k][0] = -kr[0]",
      "                    self.kr[k][0] = kr[0]",
      "a broken bond stays alive: it acts again once the grains come back within the gap"),
    M("bonds.break_time", BO,
      "                    self.t_break[k] = t",
      "                    self.t_break[k] = t + 100 * dt",
      "breaking time recorded late"),
    M("bonds.pairs_overlapping_only", BO,
      "    p = p[gap <= gap_m]",
      "    p = p[gap <= 0]",
      "bonds only between overlapping grains instead of every pair within the bond gap"),
    M("bonds.sd_absolute", BO,
      "    sd = sd_fraction * mean",
      "    sd = sd_fraction * mean * mean",
      "strength sd not a fraction of the mean"),
    M("bonds.dt_reduced_mass", BO,
      "        m_eff = material.mass / 2",
      "        m_eff = material.mass * 2",
      "the bond time-step limit uses 2 m instead of the reduced mass m/2"),
    M("bonds.strength_units", SB,
      "mean_strength_N=p[\"strength\"] * 1e-3",
      "mean_strength_N=p[\"strength\"] * 1e-2",
      "scene strength in mN converted to N with a wrong factor"),
    M("aggregates.small_bound", AG,
      "np.where(s <= small_max, SMALL, LARGE)",
      "np.where(s < small_max, SMALL, LARGE)",
      "an aggregate of 20 grains counted as large (thesis: small is 2-20)"),
    M("aggregates.directed", AG,
      "_k, label = connected_components(g, directed=False)",
      "_k, label = connected_components(g, directed=True, connection=\"strong\")",
      "bonds treated as one-way edges: strongly connected components leave every grain single"),
    M("aggregates.small_large_swapped", AG,
      "return dict(frac_single=float(np.mean(cls == SINGLE)), frac_small=float(np.mean(cls == SMALL)),\n"
      "                frac_large=float(np.mean(cls == LARGE))",
      "return dict(frac_single=float(np.mean(cls == SINGLE)), frac_small=float(np.mean(cls == LARGE)),\n"
      "                frac_large=float(np.mean(cls == SMALL))",
      "fractions of small and large aggregates swapped"),
    # ---------------------------------------------------------------- helical mixer
    M("cone.normal_outward", W,
      "            n[0] = -self.cos_a * x[0] / rho\n            n[1] = -self.cos_a * x[1] / rho",
      "            n[0] = self.cos_a * x[0] / rho\n            n[1] = self.cos_a * x[1] / rho",
      "the cone wall pushes grains outwards (radial normal component reversed)"),
    M("cone.normal_down", W,
      "        n[2] = self.sin_a",
      "        n[2] = -self.sin_a",
      "the cone wall's normal points down instead of up the slope"),
    M("cone.gap_not_perpendicular", W,
      "        gap = (R - rho) * self.cos_a",
      "        gap = (R - rho)",
      "horizontal instead of perpendicular distance to the cone (Eq. 4.6 without cos alpha)"),
    M("mixer.blade_poly_swapped", MX,
      "return 1e-3 * (-a0 + a1 * b + a2 * b ** 2 + a3 * b ** 3)",
      "return 1e-3 * (-a0 + a1 * b + a3 * b ** 2 + a2 * b ** 3)",
      "Eq. 4.3 coefficients a2 and a3 swapped"),
    M("mixer.rotation_direction", MX,
      "rot = Rotation(center=(0.0, 0.0, 0.0), omega=-omega, axis=(0.0, 0.0, 1.0))",
      "rot = Rotation(center=(0.0, 0.0, 0.0), omega=omega, axis=(0.0, 0.0, 1.0))",
      "the blade turns the wrong way (Eq. 4.5: angle beta - omega t)"),
    M("mixer.blade_friction", MX,
      '    b.info["geometry_normal_only"] = True',
      '    b.info["geometry_normal_only"] = False',
      "blade contacts get friction (the thesis: normal forces only)"),
    M("pept.radial_sign", PE,
      "    vr = v[..., 0] * er[..., 0] + v[..., 1] * er[..., 1]",
      "    vr = -v[..., 0] * er[..., 0] - v[..., 1] * er[..., 1]",
      "radial velocity sign reversed in the vector maps"),
    M("pept.frequency_bin", PE,
      "    k = int(above[np.argmax(P[above])])",
      "    k = int(above[np.argmax(P[above])]) - 1",
      "dominant frequency one bin low"),
    M("pept.top_region_above", PE,
      "        out[f] = x[f, :, 2] >= top[idx[f]] - thickness",
      "        out[f] = x[f, :, 2] >= top[idx[f]] - 2 * thickness",
      "top region twice as deep as asked"),
    # ------------------------------------------------------ two-phase growth model (ch. 7)
    M("twophase.evaporation_heats_grain", TP,
      "power += Qc - self.p.dH_v_J_kg * E",
      "power += Qc + self.p.dH_v_J_kg * E",
      "evaporation warms the grain (the sign printed in Eq. 7) instead of cooling it"),
    M("twophase.convection_sign", TP,
      "Qc = self.p.gas.h_W_m2K * self.p.a_p_m2 * (Tg - T)",
      "Qc = self.p.gas.h_W_m2K * self.p.a_p_m2 * (T - Tg)",
      "grain-gas convection drives the grain away from the gas temperature"),
    M("twophase.gas_exchange_sign", TP,
      "self.dEg[c] -= Qc",
      "self.dEg[c] += Qc",
      "the gas gains the heat the grain gains (explicit method): energy is created"),
    M("twophase.gas_vapour_sign", TP,
      "self.dCg[c] += E",
      "self.dCg[c] -= E",
      "evaporated water leaves the gas too: water is destroyed (explicit method)"),
    M("twophase.grain_water_evaporation_sign", TP,
      "dXw -= E",
      "dXw += E",
      "evaporation adds water to the grain"),
    M("twophase.water_activity_constant", TP,
      "aw = 1.0 - ti.exp(-7.96 * Xw / Cs)\n                E = ",
      "aw = 1.0 - ti.exp(-0.796 * Xw / Cs)\n                E = ",
      "a_w (Eq. 5d) with 7.96 / 10: a_w 0.47 instead of 0.998 at X_w/C_s = 0.8 (grain rates only)"),
    M("twophase.antoine_sign", TP,
      "return ti.exp(23.59 - 4045.0 / (T - 37.70))",
      "return ti.exp(23.59 - 4045.0 / (T + 37.70))",
      "Antoine Eq. 5b with + 37.70: P_sat 4x too low"),
    M("twophase.mole_fraction_swapped", TP,
      "return C * self.mf_a / (C * self.mf_a + self.mf_b)",
      "return C * self.mf_b / (C * self.mf_b + self.mf_a)",
      "Eq. 5c with MW_air and MW_w rho_air swapped"),
    M("twophase.ratkowsky_exponent_sign", TP,
      "s = b * (T - Tmin) * (1.0 - ti.exp(c * (T - Tmax)))",
      "s = b * (T - Tmin) * (1.0 - ti.exp(c * (Tmax - T)))",
      "Ratkowsky Eqs. 10, 12 with the high-temperature term mirrored"),
    M("twophase.growth_uses_maintenance_fit", TP,
      "mu = self._ratkowsky(T, self.p.growth.b1, self.p.growth.b2,",
      "mu = self._ratkowsky(T, self.p.growth.a1, self.p.growth.a2,",
      "mu_max computed with the maintenance parameters a1, a2 instead of b1, b2"),
    M("twophase.logistic_sign", TP,
      "rx = mu * X * (1.0 - X / self.p.growth.X_max_kg)",
      "rx = mu * X * (1.0 + X / self.p.growth.X_max_kg)",
      "logistic growth (Eq. 11) that accelerates towards X_max"),
    M("twophase.maintenance_dropped", TP,
      "ro2 = self.p.growth.o2_per_biomass * rx + mo * X",
      "ro2 = self.p.growth.o2_per_biomass * rx",
      "O2 for maintenance (Eq. 13, m_o X) left out"),
    M("twophase.water_production_sign", TP,
      "dXw += rw",
      "dXw -= rw",
      "metabolic water (Eq. 15) with the wrong sign"),
    M("twophase.substrate_sign", TP,
      "dCs -= self.p.growth.substrate_per_o2 * ro2",
      "dCs += self.p.growth.substrate_per_o2 * ro2",
      "substrate grows with O2 use (Eq. 16 sign)"),
    M("twophase.heat_capacity_swapped", TP,
      "Cp = (Cs + X) * self.p.cp_s + Xw * self.p.cp_w + self.X_wx * X * self.p.cp_w",
      "Cp = (Cs + X) * self.p.cp_w + Xw * self.p.cp_s + self.X_wx * X * self.p.cp_w",
      "grain heat capacity (Eq. 7) with cp_s and cp_w swapped"),
    M("twophase.alpha_slope_sign", TP,
      "a = ti.max(self.a0 + self.slope * (0.5 * (Ti + Tj) - self.aref), 0.0)",
      "a = ti.max(self.a0 - self.slope * (0.5 * (Ti + Tj) - self.aref), 0.0)",
      "alpha(T) of Eq. 8 falling with temperature"),
    M("twophase.conduction_capacity_dropped", TP,
      "fl = a * (Tj - Ti) * self.c_cond",
      "fl = a * (Tj - Ti)",
      "contact conduction without the heat capacity factor (C_s0 cp_s + X_w0 cp_w) of Eq. 8"),
    M("twophase.wall_sign", TP,
      "fl = self.awall * (Tw - self.ys[i][0]) * self.c_cond",
      "fl = self.awall * (self.ys[i][0] - Tw) * self.c_cond",
      "the wall pushes grains away from its temperature"),
    M("twophase.qss_exchange_dropped", TP,
      "BT = Q * self.outq[c] * self.rcp + self.cnt[c] * hap",
      "BT = Q * self.outq[c] * self.rcp + 0.5 * self.cnt[c] * hap",
      "quasi-steady gas energy with half the grain exchange in the denominator"),
    M("twophase.qss_upstream_cell", TP,
      "up = self.fa[k]",
      "up = self.fb[k]",
      "the quasi-steady sweep takes the inflowing gas from the cell itself, not from upstream"),
    M("twophase.inlet_temperature", TP,
      "self.dEg[c] = Q * self.qin[c] * self.rcp * self.p.gas.T_in_K",
      "self.dEg[c] = Q * self.qin[c] * self.rcp * self.p.T_init_K",
      "the explicit gas receives inlet air at the bed temperature instead of T_in"),
    M("twophase.error_scaled_wrong", TP,
      "err = err / self.p.tol",
      "err = err * self.p.tol",
      "step control that accepts errors 1/tol^2 too large"),
    M("twophase.midpoint_full_step", TP,
      "self.ys[i] = self.y[i] + 0.5 * h * self.kk[0, i]",
      "self.ys[i] = self.y[i] + h * self.kk[0, i]",
      "the midpoint stage taken at the end of the step: a first-order method"),
    M("twophase.k_linear_in_velocity", TP,
      "k = g.k_ref_m_s * np.sqrt(v / g.v_ref_m_s) if",
      "k = g.k_ref_m_s * (v / g.v_ref_m_s) if",
      "mass transfer linear in the superficial velocity instead of its square root (Eq. 6)"),
    M("twophase.cell_volume_eq4c", TG,
      "volume_m3=d_p * w * w",
      "volume_m3=w * w * w",
      "gas cell volume a cube of the cell width instead of one grain thick (Eq. 4c)"),
    M("twophase.slab_scaling_inverted", TM,
      "self.slabs = p.gas.drum_length_m / self.d_p",
      "self.slabs = self.d_p / p.gas.drum_length_m",
      "drum aeration and O2 uptake scaled by d_p / L instead of L / d_p"),
    M("twophase.cp_gas_vapour_sign", TPA,
      "return self.cp_air + self.C_in / self.rho_air * self.cp_vap",
      "return self.cp_air - self.C_in / self.rho_air * self.cp_vap",
      "humid-air heat capacity (Eq. 4b) with the vapour subtracted"),
    M("darcy.offdiagonal_sign", DA,
      "vals += [-np.ones(ra.size), -np.ones(ra.size)]",
      "vals += [np.ones(ra.size), np.ones(ra.size)]",
      "Eq. 1 with + P_j: not the Laplacian (AMG and direct)"),
    M("darcy.neumann_as_dirichlet", DA,
      "rows, cols, vals = [np.arange(n)], [np.arange(n)], [deg[bed].astype(float)]",
      "rows, cols, vals = [np.arange(n)], [np.arange(n)], [np.full(n, 4.0)]",
      "faces to OUTSIDE cells counted as P = 0 neighbours: the impermeable wall leaks (AMG, direct)"),
    M("darcy.jacobi_increment_stop", DA,
      "err = math.inf if r_use >= 1.0 else d * r_use / (1.0 - r_use)",
      "err = d",
      "Jacobi stops on the size of the last increment (understates the error ~M^2 times)"),
    M("darcy.conductance_inverted", DA,
      "        c = Q / S",
      "        c = S / Q",
      "flows scaled by S/Q: the inlet does not deliver the aeration rate"),
    M("darcy.flow_uphill", DA,
      "swap = (dP < 0) | ((dP == 0) & (kf[fa] == HEADSPACE))",
      "swap = (dP > 0) | ((dP == 0) & (kf[fa] == HEADSPACE))",
      "faces oriented uphill: the gas runs from low to high pressure"),
    # ---------------------------------------------------------------- read-outs of ch. 2 and ch. 5
    M("flowing_layer.rotation_sense", FLL,
      "cross = r_prev[:, 0] * r[:, 1] - r_prev[:, 1] * r[:, 0]",
      "cross = r_prev[:, 1] * r[:, 0] - r_prev[:, 0] * r[:, 1]",
      "the angular rate of a grain read with the wrong sign: a bed turning as a solid body "
      "reads as flowing back"),
    M("flowing_layer.entries_every_interval", FLL,
      "self._entries += enter",
      "self._entries += self._state | enter",
      "passes through the layer counted once per interval spent in it, not once per entry"),
    M("surface.sense_of_rotation_ignored", SU,
      "* (1.0 if omega_sign >= 0 else -1.0)",
      "* (1.0 if omega_sign >= 0 else 1.0)",
      "the surface angle of a drum turning clockwise keeps the sign of the lab-frame slope (a "
      "rolling bed reads negative)"),
    M("surface.gap_rule_dropped", SU,
      "heights.append(tb[jumps[0]] if len(jumps) else tb[-1])",
      "heights.append(tb[-1])",
      "grains in flight or on a baffle count as the free surface"),
    M("surface.slope_not_atan", SU,
      "math.degrees(math.atan(slope))",
      "math.degrees(slope)",
      "the slope read as an angle in radians (37 deg reads 43)"),
    M("moisture.gradient_signed", MO2,
      "np.max(np.abs(m - mean)) / mean",
      "np.max(m - mean) / mean",
      "a slice drier than the bed mean is no gradient"),
    M("moisture.scatter_over_n", MO2,
      "np.max(2.0 * sd / np.sqrt(n)) / mean",
      "np.max(2.0 * sd / n) / mean",
      "the standard error of a slice mean divided by n instead of sqrt(n)"),
    M("moisture.gone_not_reset", MO2,
      "        else:\n            gone = None",
      "        else:\n            pass",
      "a gradient that comes back after a flat snapshot still counts as gone from the first one"),
    M("sampling.sd_is_variance", SA,
      'out["sd"][b] = vb[sel].std()',
      'out["sd"][b] = vb[sel].var()',
      "the slice spread reported as a variance"),
    # ---------------------------------------------------------------- the 3D fill and its read-out
    M("fill.random_batch_overlaps", FI,
      "            if ok[i]:\n                ok[j] = False",
      "            if ok[i]:\n                pass",
      "random places drawn in one batch may overlap each other"),
    M("fill.random_outside_the_mantle", FI,
      "c = keep(c[np.hypot(c[:, 0], c[:, 2]) <= rc])",
      "c = keep(c[np.hypot(c[:, 0], c[:, 2]) <= radius])",
      "random places reach into the mantle (a centre closer than d / 2 to it)"),
    M("kinematics.rate_sense", KI,
      "q = (x[:, 2] * v[:, 0] - x[:, 0] * v[:, 2]) / (r2 * omega_rad_s)",
      "q = (x[:, 0] * v[:, 2] - x[:, 2] * v[:, 0]) / (r2 * omega_rad_s)",
      "a grain turning with the drum reads as carried back: the bed looks like one flowing layer"),
    M("packing.parallel_bonds_not_aligned", PK,
      "aligned = (c < 0.1) | (c > 0.9)",
      "aligned = c < 0.1",
      "bonds along the drum axis do not count as lattice bonds (a cubic lattice reads two "
      "thirds aligned)"),
    # ---------------------------------------------------------------- two colourings in one run
    M("drums.both_bits_swapped", "ssf_taichi/drums.py",
      "tag = ((x[:, 1] > 0) + 2 * layer_tags(x, axis=-1)).astype(np.int32)",
      "tag = (2 * (x[:, 1] > 0) + layer_tags(x, axis=-1)).astype(np.int32)",
      "colouring=both: the axial half lands in the layer bit and the layer in the half bit"),
    M("analysis_run.tag_bit_ignored", "ssf_taichi/analysis_run.py",
      "return tag if b is None else (tag >> int(b)) & 1",
      "return tag if b is None else tag & 1",
      "colouring=both: the radial entropy reads the axial half instead of the layer"),
    M("drums.baffle_twist_ignored", "ssf_taichi/drums.py",
      "baffles.curved_3d(R, L, n_baffles, baffle_height, d, twist=baffle_twist,",
      "baffles.curved_3d(R, L, n_baffles, baffle_height, d, twist=math.pi / 2,",
      "drum3d: the curved baffles turn a quarter turn whatever baffle_twist says"),
    M("analysis_run.axial_centre_wrong_axis", "ssf_taichi/analysis_run.py",
      'row["axial_centre_m"] = float(np.mean(st["x"][:, 1]))',
      'row["axial_centre_m"] = float(np.mean(st["x"][:, 2]))',
      "the bed's axial centre is read along the vertical instead of the drum axis"),
    M("model.capacity_ignores_geometry", "ssf_taichi/model.py",
      "cell_capacity = max(cell_capacity, per_axis ** d + int(np.ceil(1.25 * geo)))",
      "cell_capacity = max(cell_capacity, int(np.ceil(0.25 * geo)))",
      "the grid-cell capacity leaves out the geometry particles a cell holds (helical baffles overflow)"),
    M("model.geometry_cells_one_pose", "ssf_taichi/model.py",
      "times = [0.0] if om == 0 else [2 * np.pi * k / (n_poses * om) for k in range(n_poses)]",
      "times = [0.0]",
      "the geometry's cell count is taken at t = 0 only, not over the turn"),
    M("sweep.retry_starts_afresh", "ssf_taichi/sweep.py",
      'return "resume"',
      'return "afresh"',
      "a sweep run retried after its worker died starts afresh instead of going on from its checkpoint"),
    M("sweep.retry_ignores_the_command", "ssf_taichi/sweep.py",
      'if s.get("command") != command:',
      'if False:',
      "a retry takes over the folder of another run (another seed) instead of leaving it refused"),
    # ---------------------------------------------------------------- read-outs and yields found
    # without a mutant by an audit of the registry (each with the test that now pins it)
    M("twophase.o2_per_biomass_inverted", TPA,
      "return MW_O2 / (self.Y_xo * MW_BIOMASS)",
      "return MW_O2 * self.Y_xo / MW_BIOMASS",
      "Eq. 13: O2 per biomass grown multiplied by Y_xo instead of divided (1.52 instead of 1.13 kg/kg)"),
    M("twophase.capacity_cp_swapped", TPA,
      "return self.C_s0_kg * self.cp_s + self.X_w0_kg * self.cp_w",
      "return self.C_s0_kg * self.cp_w + self.X_w0_kg * self.cp_s",
      "Eq. 8's capacity with the heat capacities of dry matter and water swapped"),
    M("probe_fit.wall_term_sign", "ssf_taichi/modules/probe_fit.py",
      "- alpha_wall * wall * th)",
      "+ alpha_wall * wall * th)",
      "the needle-probe response gains heat from the wall instead of losing it"),
    M("twophase.superficial_velocity_half", TP,
      "self.v_unit = through / (2 * grid.face_m2)",
      "self.v_unit = through / grid.face_m2",
      "Eq. 6: the through-flow counted twice (in and out) is not halved: velocity, and k, too high"),
    M("twophase.face_area_square", TG,
      "face_m2=d_p * w,",
      "face_m2=w * w,",
      "the gas cell's face taken as a cell width square instead of one grain deep"),
    M("twophase.rim_grains_sign", TM,
      "rim = R - np.hypot(x[:, 0], x[:, 1]) - r",
      "rim = R - np.hypot(x[:, 0], x[:, 1]) + r",
      "the clearance to the mantle measured from the grain's far side: no grain touches the wall"),
    M("twophase.rh_outlet_molar_mass", TM,
      "/ (MW_WATER * psat_Pa(T_out))",
      "/ (MW_O2 * psat_Pa(T_out))",
      "outlet relative humidity with the molar mass of O2 instead of water"),
    M("twophase.outlet_temperature_unweighted", TM,
      'T_out = float((q * g["T"][a]).sum() / q.sum())',
      'T_out = float(g["T"][a].mean())',
      "outlet temperature the plain mean of the outlet cells, not weighted by their flows"),
    M("twophase.biomass_per_current_substrate", TM,
      'biomass=float(st["X"].sum() / (self.n * p.C_s0_kg)))',
      'biomass=float(st["X"].sum() / st["C_s"].sum()))',
      "biomass yield per kg of the substrate left instead of per kg of initial dry matter"),
    M("twophase.qss_water_activity", TP,
      "aw = 1.0 - ti.exp(-7.96 * Xw / Cs)\n            self.sumhT[c] += hap * T",
      "aw = 1.0 - ti.exp(-0.796 * Xw / Cs)\n            self.sumhT[c] += hap * T",
      "the quasi-steady gas's water activity with a tenth of the isotherm's exponent"),
    M("twophase.qss_inlet_temperature", TP,
      "AT = Q * self.qin[c] * self.rcp * self.p.gas.T_in_K",
      "AT = Q * self.qin[c] * self.rcp * self.p.T_init_K",
      "the quasi-steady gas's inlet air at the bed's initial temperature instead of the inlet's"),
    M("analysis_run.dispersion_profile_mirrored", "ssf_taichi/analysis_run.py",
      "D = fit_dispersion([np.asarray(c, float) + L / 2 for _, c, _ in use]",
      "D = fit_dispersion([L / 2 - np.asarray(c, float) for _, c, _ in use]",
      "the run's dispersion fit reads the profiles from the wrong end plate"),
    M("drums.incline_sin_cos_swapped", "ssf_taichi/drums.py",
      "b.gravity = (0.0, -GRAVITY * math.sin(incline_rad), -GRAVITY * math.cos(incline_rad))",
      "b.gravity = (0.0, -GRAVITY * math.cos(incline_rad), -GRAVITY * math.sin(incline_rad))",
      "an inclined drum's gravity with sine and cosine swapped (70 instead of 20 degrees)"),
    M("heat.source_window_ignored", H,
      "min(t1, self.t_off_s) - max(t0, self.t_on_s)",
      "t1 - t0",
      "a heat source heats at every step, outside its on/off window too"),
    M("water.share_fraction_per_step", WA,
      "self._f = float(p.u_per_s * p.step_s)",
      "self._f = float(p.u_per_s)",
      "a water step shares u of the free water whatever its length, not u dt_w"),
    M("sampling.surface_below_top_grain", SA,
      "s0 = s[band].min() - grain_radius",
      "s0 = s[band].min() + grain_radius",
      "the depth profile's free surface a grain radius below the top grain's centre, not above"),
    M("entropy.slice_mean_unweighted", "ssf_taichi/analysis/entropy.py",
      "mean = float(np.sum(per_slice[ok] * counts[ok]) / np.sum(counts[ok]))",
      "mean = float(np.mean(per_slice[ok]))",
      "the 3D slice entropy's mean not weighted by the grains of each slice"),
    M("axial.series_decay_linear_in_k", "ssf_taichi/analysis/axial.py",
      "amp = np.exp(-(k**2) * np.pi**2 * tau) / k",
      "amp = np.exp(-k * np.pi**2 * tau) / k",
      "Eq. 3.10: the series' modes decay with k instead of k^2 (the higher modes live too long)"),
    M("axial.series_colour_side", "ssf_taichi/analysis/axial.py",
      "return 0.5 + 2.0 / np.pi * np.sum(amp * shape, axis=0)",
      "return 0.5 - 2.0 / np.pi * np.sum(amp * shape, axis=0)",
      "Eq. 3.10 puts colour 1 in the other half"),
    M("axial.entropy_not_normalised", "ssf_taichi/analysis/axial.py",
      "return float(np.sum(w * _two_fraction(C)) / np.sum(w) / s0)",
      "return float(np.sum(w * _two_fraction(C)) / np.sum(w))",
      "Eq. 3.11's axial entropy not divided by that of the bed's mean composition"),
    M("entropy.cells_unweighted", "ssf_taichi/analysis/entropy.py",
      "return float(np.sum(s_cells * n_cell) / n / s0)",
      "return float(np.mean(s_cells) / s0)",
      "Eq. 2.5: the cells' entropies not weighted by their grains"),
    M("darcy.order_uphill", DA,
      'return cells[np.argsort(-Pf[cells], kind="stable")].astype(np.int32)',
      'return cells[np.argsort(Pf[cells], kind="stable")].astype(np.int32)',
      "the quasi-steady sweep runs from low to high pressure (against the flow)"),
    M("appendix.a2_metabolic_water_sign", "ssf_taichi/twophase/appendix.py",
      "+ o * Y_wo * MW_w",
      "- o * Y_wo * MW_w",
      "Eq. A2: metabolic water taken away instead of produced"),
    M("appendix.a3_nitrogen_dropped", "ssf_taichi/twophase/appendix.py",
      "dSDM = -o * Y_so * MW_s - o * Y_no * MW_n",
      "dSDM = -o * Y_so * MW_s",
      "Eq. A3 without the nitrogen source's share of the dry-matter loss"),
    M("appendix.a4_dry_matter_sign", "ssf_taichi/twophase/appendix.py",
      "x_ws = (x_ws_initial + dW) / (1.0 + dSDM)",
      "x_ws = (x_ws_initial + dW) / (1.0 - dSDM)",
      "Eq. A4: the dry matter grows as it is used"),
)


# ------------------------------------------------------------------ snapshot and copies

def _ignore(root: Path):
    import fnmatch

    def ignore(dirname, names):
        out = set()
        top = Path(dirname).resolve() == root
        for n in names:
            if top and (n in SKIP_TOP or n.startswith(".mutation")):
                out.add(n)
            elif any(fnmatch.fnmatch(n, p) for p in SKIP_ANY):
                out.add(n)
        return out
    return ignore


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=_ignore(src.resolve()), symlinks=True)
    return dst


def venv_python() -> str:
    p = ROOT / ".venv" / "bin" / "python"
    return str(p) if p.exists() else sys.executable


def suite_env(copy: Path, ticache: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTEST_ADDOPTS")}
    env.update(PYTHONPATH=str(copy), SSF_CACHE=str(copy / ".ssf_cache"),
               TI_OFFLINE_CACHE_FILE_PATH=str(ticache), MPLBACKEND="Agg",
               PYTHONDONTWRITEBYTECODE="1", COLUMNS="200")
    return env


def sanity_check(copy: Path, python: str, env: dict) -> None:
    """The copy's packages must be the ones imported (not the editable install)."""
    code = "import ssf_taichi, scenes; print(ssf_taichi.__file__); print(scenes.__file__)"
    res = subprocess.run([python, "-c", code], cwd=copy, env=env, capture_output=True, text=True,
                         timeout=300)
    lines = [ln.strip() for ln in res.stdout.splitlines() if ln.strip()]
    paths = [Path(ln).resolve() for ln in lines[-2:]] if len(lines) >= 2 else []
    base = copy.resolve()
    ok = res.returncode == 0 and len(paths) == 2 and all(base in p.parents for p in paths)
    if not ok:
        sys.exit(f"ABORT: the copy's packages are not the ones imported (PYTHONPATH={copy}):\n"
                 f"  rc={res.returncode} stdout={res.stdout!r}\n  stderr={res.stderr[-2000:]!r}\n"
                 "fix the import isolation before trusting any mutant result")
    print(f"sanity: ssf_taichi -> {paths[0]}\n        scenes     -> {paths[1]}", flush=True)


def test_args(copy: Path, first: tuple = ()) -> list[str]:
    """Every test file of the copy, the physics-heavy ones first. The files are listed one by
    one: pytest (>= 8) folds overlapping arguments such as `a.py tests/` into the directory and
    would lose the order."""
    found = sorted({p.relative_to(copy).as_posix() for pat in ("test_*.py", "*_test.py")
                    for p in (copy / "tests").rglob(pat)})
    lead = [f for f in dict.fromkeys(tuple(first) + FAST_TESTS) if f in found]
    return lead + [f for f in found if f not in lead]


# ------------------------------------------------------------------ snippets

def check_snippet(root: Path, m: Mutant) -> str | None:
    """None if the mutant can be applied to the tree at `root`, else why not."""
    path = root / m.file
    if not path.exists():
        return f"missing file {m.file}"
    text = path.read_text()
    n = text.count(m.original)
    if n != 1:
        return (f"original snippet found {n} times in {m.file} (must be exactly once): "
                f"{m.original!r}")
    if m.original == m.mutated:
        return "mutated snippet equals the original"
    new = text.replace(m.original, m.mutated)
    try:
        compile(new, str(path), "exec")
    except SyntaxError as e:
        return f"mutated {m.file} does not compile: {e}"
    return None


def apply_mutant(root: Path, m: Mutant) -> None:
    path = root / m.file
    text = path.read_text()
    assert text.count(m.original) == 1, m.id
    path.write_text(text.replace(m.original, m.mutated))


# ------------------------------------------------------------------ running the suite

_FAIL_RE = re.compile(r"^(FAILED|ERROR) (\S+(?:\[[^\]]*\])?)(?: - (.*))?$")


def _first_failure(out: str) -> tuple[str, str]:
    """(first failing test id, its message) from pytest's short summary; the message falls back
    to the first `E ` line of the report."""
    test = msg = ""
    for line in out.splitlines():
        mt = _FAIL_RE.match(line.strip())
        if mt:
            test, msg = mt.group(2), (mt.group(3) or "").strip()
            break
    if test and (not msg or msg.endswith("...")):
        for line in out.splitlines():
            if line.startswith("E ") and line[1:].strip():
                msg = line[1:].strip()
                break
    return test, msg


_procs: set = set()
_procs_lock = threading.Lock()


def run_suite(copy: Path, python: str, env: dict, args: list[str], timeout: float,
              log: Path) -> dict:
    cmd = [python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *args]
    t0 = time.monotonic()
    with open(log, "w") as fh:
        fh.write("$ " + " ".join(cmd) + f"\n(cwd {copy})\n")
        fh.flush()
        proc = subprocess.Popen(cmd, cwd=copy, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
        with _procs_lock:
            _procs.add(proc)
        timed_out = False
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
            _kill(proc)
            rc = proc.wait()
        finally:
            with _procs_lock:
                _procs.discard(proc)
    secs = time.monotonic() - t0
    out = log.read_text(errors="replace")
    test, msg = _first_failure(out)
    if timed_out:
        status = "timeout"
    elif rc == 0:
        status = "survived"
    elif rc == 1:
        status = "killed"
    elif rc < 0:
        status = "killed"
        msg = f"crash: test process killed by signal {-rc}" + (f"; {msg}" if msg else "")
    else:
        status = "error"
        msg = f"pytest exit {rc} (collection/usage error)" + (f"; {msg}" if msg else "")
    tail = out.strip().splitlines()[-1] if out.strip() else ""
    return dict(status=status, rc=rc, test=test, message=msg[:300], seconds=round(secs, 1),
                last_line=tail[:300], log=str(log))


def _kill(proc) -> None:
    """End the process group this script started for one suite run (only that group)."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


# ------------------------------------------------------------------ main

def _table(rows: list[dict]) -> str:
    w_id = max([len("id")] + [len(r["id"]) for r in rows])
    w_file = max([len("file")] + [len(r["file"]) for r in rows])
    head = f"{'id':<{w_id}}  {'file':<{w_file}}  {'status':<8}  {'seconds':>7}  killing test"
    lines = [head, "-" * len(head)]
    for r in rows:
        what = r.get("test") or r.get("message") or ""
        if r["status"] == "killed" and r.get("message", "").startswith("crash"):
            what = r["message"] + (f" ({r['test']})" if r.get("test") else "")
        if r["status"] in ("error", "timeout", "survived") and not r.get("test"):
            what = r.get("message", "")
        secs = f"{r['seconds']:.0f}" if r.get("seconds") is not None else "-"
        lines.append(f"{r['id']:<{w_id}}  {r['file']:<{w_file}}  {r['status']:<8}  {secs:>7}  {what}")
    return "\n".join(lines)


def _git_head() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True).stdout.strip()
        return head + (" (+ uncommitted changes)" if dirty else "")
    except OSError:
        return "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", metavar="ID", help="run only these mutants")
    ap.add_argument("--list", action="store_true", help="print the table (and snippet check), run nothing")
    ap.add_argument("--jobs", type=int, default=1, help="mutants run in parallel (default 1)")
    ap.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                    help=f"seconds per suite run (default {DEFAULT_TIMEOUT_S})")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copies and logs")
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    ap.add_argument("--skip-baseline", action="store_true",
                    help="do not run the unmutated suite first (only allowed with --only)")
    ap.add_argument("--retries", type=int, default=0,
                    help="re-snapshot and retry a failing baseline this many times")
    ap.add_argument("--retry-wait", type=float, default=300.0, help="seconds between retries")
    ap.add_argument("--ti-cache", metavar="DIR",
                    default=str(Path.home() / ".cache" / "ssf_taichi_mutation" / "ticache"),
                    help="Taichi offline kernel cache shared by the runs of this check")
    a = ap.parse_args(argv)

    ids = [m.id for m in MUTANTS]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        sys.exit(f"ABORT: duplicate mutant ids {dup}")
    selected = list(MUTANTS)
    if a.only:
        unknown = [i for i in a.only if i not in ids]
        if unknown:
            sys.exit(f"ABORT: unknown mutant ids {unknown}; see --list")
        selected = [m for m in MUTANTS if m.id in a.only]
    if a.skip_baseline and not a.only:
        sys.exit("ABORT: --skip-baseline is only allowed together with --only")

    if a.list:
        bad = 0
        for m in selected:
            why = check_snippet(ROOT, m)
            bad += why is not None
            print(f"{m.id:<42} {m.file:<30} {'ok' if why is None else 'SNIPPET ERROR'}\n"
                  f"    breaks: {m.breaks}" + (f"\n    !! {why}" if why else ""))
        print(f"{len(selected)} mutants, {bad} snippet errors")
        return 1 if bad else 0

    t_start = time.monotonic()
    python = venv_python()
    work = Path(tempfile.mkdtemp(prefix="ssf_mutation_"))
    logs = work / "logs"
    logs.mkdir()
    ticache = Path(a.ti_cache)
    ticache.mkdir(parents=True, exist_ok=True)
    print(f"mutation check: {len(selected)} mutants, jobs {a.jobs}, timeout {a.timeout:.0f} s, "
          f"work dir {work}\nrepository {ROOT} at {_git_head()}\npython {python}", flush=True)
    results: list[dict] = []
    baseline = None
    code = 2
    try:
        # snapshot (re-taken on a baseline retry) and baseline
        for attempt in range(a.retries + 1):
            snap = work / f"snapshot{attempt}"
            copy_tree(ROOT, snap)
            if a.skip_baseline:
                break
            bdir = copy_tree(snap, work / f"baseline{attempt}")
            env = suite_env(bdir, ticache)
            sanity_check(bdir, python, env)
            print("baseline: running the unmutated suite ...", flush=True)
            baseline = run_suite(bdir, python, env, test_args(bdir), a.timeout,
                                 logs / f"baseline{attempt}.log")
            baseline["status"] = "passed" if baseline["rc"] == 0 else "failed"
            print(f"baseline: {baseline['status']} in {baseline['seconds']:.0f} s "
                  f"({baseline['last_line']})", flush=True)
            if not a.keep:
                shutil.rmtree(bdir, ignore_errors=True)
            if baseline["rc"] == 0:
                break
            print(f"baseline FAILED: {baseline['test'] or baseline['message']} (log {baseline['log']})",
                  flush=True)
            if attempt < a.retries:
                print(f"retrying with a fresh snapshot in {a.retry_wait:.0f} s "
                      "(a colleague may be in the middle of an edit)", flush=True)
                time.sleep(a.retry_wait)
        else:
            print("ABORT: the unmutated suite does not pass; the mutation check needs a green "
                  "baseline", flush=True)
            return 2
        if a.skip_baseline:
            env = suite_env(snap, ticache)
            sanity_check(snap, python, env)

        # snippet checks against the snapshot (loud: counted as errors)
        runnable = []
        for m in selected:
            why = check_snippet(snap, m)
            if why is None:
                runnable.append(m)
            else:
                print(f"SNIPPET ERROR {m.id}: {why}", flush=True)
                results.append(dict(id=m.id, file=m.file, status="error", rc=None, test="",
                                    message=f"snippet: {why}", seconds=None, breaks=m.breaks))

        done = [0]
        lock = threading.Lock()

        def one(m: Mutant) -> dict:
            cdir = copy_tree(snap, work / f"m_{m.id}")
            try:
                apply_mutant(cdir, m)
                r = run_suite(cdir, python, suite_env(cdir, ticache),
                              test_args(cdir, FIRST_TESTS.get(m.file, ())), a.timeout,
                              logs / f"{m.id}.log")
            finally:
                if not a.keep:
                    shutil.rmtree(cdir, ignore_errors=True)
            r.update(id=m.id, file=m.file, breaks=m.breaks)
            with lock:
                done[0] += 1
                print(f"[{done[0]}/{len(runnable)}] {m.id}: {r['status']} in {r['seconds']:.0f} s"
                      f"  {r['test'] or r['message'] or r['last_line']}", flush=True)
            return r

        with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as pool:
            futs = [pool.submit(one, m) for m in runnable]
            for fut in as_completed(futs):
                results.append(fut.result())
        order = {m.id: k for k, m in enumerate(MUTANTS)}
        results.sort(key=lambda r: order[r["id"]])

        counts = {s: sum(r["status"] == s for r in results)
                  for s in ("killed", "survived", "error", "timeout")}
        wall = time.monotonic() - t_start
        print("\n" + _table(results))
        survivors = [r for r in results if r["status"] != "killed"]
        for r in survivors:
            print(f"\n{r['status'].upper()}: {r['id']} ({r['file']}): {r['breaks']}"
                  + (f"\n    {r['message']}" if r.get("message") else ""))
        summary = (f"mutants: {counts['killed']} killed, {counts['survived']} survived, "
                   f"{counts['error']} errors, {counts['timeout']} timeouts of {len(results)}")
        print(f"\n{summary}\nwall time {wall / 60:.1f} min"
              + (f"; logs in {logs}" if a.keep else ""), flush=True)
        code = 0 if counts["killed"] == len(results) else 1
        if a.json:
            Path(a.json).write_text(json.dumps(dict(
                repository=str(ROOT), revision=_git_head(), python=python, jobs=a.jobs,
                timeout_s=a.timeout, baseline=baseline, mutants=results, counts=counts,
                summary=summary, wall_s=round(wall, 1), exit_status=code), indent=1))
        return code
    except KeyboardInterrupt:
        with _procs_lock:
            for p in list(_procs):
                _kill(p)
        print("interrupted", flush=True)
        return 130
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
