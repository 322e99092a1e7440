"""Case family: the time-step guards every run uses (material.time_step_limits, choose_dt).

No simulation runs here: the case tabulates the default dt, the accepted limit and which
constraint binds, for the materials and variants the scenes use, and records the refusal
message a user dt above the limit gets. The run-time guards (NaN/inf, overlap, kinetic
energy, domain, grid overflow) are exercised by tests/test_extremes.py.
"""
from __future__ import annotations

import math

from ..errors import SSFInputError
from ..material import MIN_STEPS_PER_CONTACT, PEA, SAFETY_TANGENTIAL, STEPS_PER_CONTACT, WHEAT, \
    choose_dt, time_step_limits
from .common import case_result, fmt, register


def _binding(lim) -> str:
    t_min = min(lim["t_n_pair"], lim["t_n_wall"])
    opts = {"contact time t_n/%d" % STEPS_PER_CONTACT: t_min / STEPS_PER_CONTACT,
            "pair friction %.2g x 2/lambda" % SAFETY_TANGENTIAL: SAFETY_TANGENTIAL * lim["dt_tangential_pair"],
            "wall friction %.2g x 2/lambda" % SAFETY_TANGENTIAL: SAFETY_TANGENTIAL * lim["dt_tangential_wall"]}
    return min(opts, key=opts.get)


@register("guards", "Time-step guards: default dt, limit, refusal", order=5)
def guards_case(ctx) -> dict:
    variants = [("wheat", WHEAT), ("wheat, rotation", WHEAT.with_(rotation=True)),
                ("wheat, clamped", WHEAT.with_(clamp_normal=True)),
                ("wheat, k_n x16", WHEAT.with_(k_n=WHEAT.k_n * 16, eta_n=WHEAT.eta_n * 4)),
                ("wheat, k_n x1000", WHEAT.with_(k_n=WHEAT.k_n * 1000, eta_n=WHEAT.eta_n * math.sqrt(1000))),
                ("pea", PEA), ("pea, rotation", PEA.with_(rotation=True))]
    rows, data = [], {}
    for name, mat in variants:
        lim = time_step_limits(mat)
        data[name] = lim
        rows.append([name, fmt(lim["t_n_pair"], 4), fmt(lim["t_n_wall"], 4), fmt(lim["e_pair"], 4),
                     fmt(lim["e_wall"], 4), fmt(lim["dt_tangential_pair"]), fmt(lim["dt_tangential_wall"]),
                     fmt(lim["dt_default"], 4), fmt(lim["dt_limit"], 4), _binding(lim)])
    lim = time_step_limits(WHEAT)
    try:
        choose_dt(WHEAT, 2 * lim["dt_limit"])
        msg = "(not refused!)"
    except SSFInputError as e:
        msg = str(e)
    res = case_result(
        "Time-step guards",
        "docs/model.md sections 1.2 and 1.6: t_n and e from the analytic spring-dashpot solution; explicit viscous "
        "friction stable for lambda dt < 2, lambda = gamma (sum 1/m + sum R^2/I).",
        "none (tabulation)")
    res["tables"].append(dict(
        title=f"Default dt = min(t_n/{STEPS_PER_CONTACT}, {SAFETY_TANGENTIAL} x 2/lambda_pair, "
              f"{SAFETY_TANGENTIAL} x 2/lambda_wall); accepted without --unsafe up to "
              f"min(t_n/{MIN_STEPS_PER_CONTACT}, 2/lambda_pair, 2/lambda_wall)",
        columns=["material", "t_n pair (s)", "t_n wall (s)", "e pair", "e wall", "2/lambda pair (s)",
                 "2/lambda wall (s)", "dt default (s)", "dt limit (s)", "default set by"],
        rows=rows))
    res["notes"] += [
        f"A user dt above the limit is refused before anything runs; for wheat at 2 x limit: \"{msg}\"",
        "The run driver prints the dt and its limit and stores dt_s, dt_source, unsafe and "
        "dt_limits_s (this table's row) in summary.json.",
        "The tangential limits are single-contact rates; a grain with several contacts has a larger "
        "lambda_max (friction and stiffness cases).",
    ]
    res["headline_text"] = [dict(
        text=f"default dt (wheat): {fmt(lim['dt_default'], 4)} s without rotation "
             f"({_binding(lim)}), {fmt(data['wheat, rotation']['dt_default'], 4)} s with rotation "
             f"({_binding(data['wheat, rotation'])}); accepted up to {fmt(lim['dt_limit'], 3)} / "
             f"{fmt(data['wheat, rotation']['dt_limit'], 3)} s", key="dt_default_s", value=lim["dt_default"])]
    res["headline"] = {k: dict(dt_default_s=v["dt_default"], dt_limit_s=v["dt_limit"]) for k, v in data.items()}
    res["data"] = dict(limits=data, refusal_message=msg)
    return res
