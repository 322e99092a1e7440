"""Case family: the integrator choice, damping at the lagged or the predicted velocity.

Material.velocity_estimate: 'lagged' evaluates every damping term at v(t - dt/2) (the thesis'
leap-frog); 'predicted' (the default) the normal dashpot at v(t - dt/2) + a(t - dt) dt/2 and
the tangential law at the lagged velocity; 'predicted_all' both at the predicted one.
This case runs nothing of its own: it combines the collision sweep (accuracy and cost of the
normal dashpot; a head-on collision has no tangential slip, so 'predicted_all' equals
'predicted' there) with the friction sweep (stability of the tangential term) and, when the
stiffness case ran first, the settled bed's friction operator.
Reported: restitution error at the default dt, observed order, the run-time factor to halve
the error, the run time the lagged scheme needs to reach the predicted scheme's error, the
per-step cost of each estimate, and the measured friction stability limit.
"""
from __future__ import annotations

import numpy as np

from . import collisions, friction
from .common import case_result, cost_to_halve, fine_order, fmt, register


def _interp_walltime(rows, target):
    """Wall time at which the |error| curve (log-log, piecewise linear) reaches `target`."""
    pts = sorted((r["wall_s"], abs(r["err_e_mean"])) for r in rows)
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if (e0 - target) * (e1 - target) <= 0 and e0 > 0 and e1 > 0 and e0 != e1:
            f = (np.log(target) - np.log(e0)) / (np.log(e1) - np.log(e0))
            return float(np.exp(np.log(t0) + f * (np.log(t1) - np.log(t0))))
    # extrapolate along the observed first-order slope beyond the finest point
    t_last, e_last = pts[-1]
    return float(t_last * e_last / target) if target < e_last else None


@register("integrator", "Integrator choice: damping at the lagged or the predicted velocity", order=40)
def integrator_case(ctx) -> dict:
    col = collisions.sweep(ctx)
    fr = friction.sweep(ctx)
    th = friction.thresholds(fr["rows"])
    runs = col["runs"]
    res = case_result(
        "Integrator choice: lagged against predicted damping velocity",
        "Collision and friction references of the two cases above.",
        "Material.velocity_estimate ('lagged', 'predicted' = default, 'predicted_all')")
    rows, head, text, err_pairs = [], {}, [], []
    est_rows = {}
    for kind in ("pair", "wall"):
        for est in ("lagged", "predicted"):
            sel = [r for r in runs if r["kind"] == kind and not r["clamped"] and r["estimate"] == est]
            if sel:
                est_rows[(kind, est)] = sel
    for kind in ("pair", "wall"):
        if (kind, "lagged") not in est_rows or (kind, "predicted") not in est_rows:
            continue
        lag = est_rows[(kind, "lagged")]
        pre = est_rows[(kind, "predicted")]
        dl = [r for r in lag if r["default_dt"]][0]
        dp = [r for r in pre if r["default_dt"]][0]
        ol = fine_order([r["dt_s"] for r in lag], [r["err_e_mean"] for r in lag])
        above = [r for r in pre if abs(r["err_e_mean"]) > 2 * r["err_e_mean_unc"]]
        op = fine_order([r["dt_s"] for r in above], [r["err_e_mean"] for r in above])
        err_pairs.append((dl["err_e_mean"], dp["err_e_mean"]))
        t_match = _interp_walltime(lag, abs(dp["err_e_mean"]))
        ratio = t_match / dp["wall_s"] if t_match else None
        for est, d, o in (("lagged", dl, ol), ("predicted", dp, op)):
            rows.append([kind, est, fmt(d["e_mean"], 5), fmt(d["err_e_mean"]), fmt(d["err_e_worst"]),
                         fmt(o), fmt(cost_to_halve(o)), fmt(d["wall_s"] / dl["wall_s"])])
        head[f"{kind}_lagged_walltime_to_match_predicted"] = ratio
        text.append(dict(
            text=f"integrator ({kind}): at the default dt the predicted estimate's restitution error is "
                 f"{fmt(dp['err_e_mean'], 2)} against {fmt(dl['err_e_mean'], 2)} lagged; the lagged scheme "
                 f"needs about x{fmt(ratio, 2)} the run time to match it; per-step cost ratio "
                 f"predicted/lagged {fmt(dp['wall_s'] / dl['wall_s'], 3)}", key=None, value=None))
    res["tables"].append(dict(
        title="Normal dashpot: restitution at the default dt (unclamped; 'predicted_all' is identical here)",
        columns=["kind", "estimate", "e", "e err mean", "e err worst phase", "order", "run time x to halve",
                 "wall time / lagged"],
        rows=rows))
    trows = []
    for key, t in th.items():
        trows.append([key, fmt(t["largest_stable_lambda_dt"]), fmt(t["smallest_unstable_lambda_dt"]),
                      f"< {t['theory_lambda_dt']:g}", fmt(t["default_lambda_dt"]), fmt(t["default_stable"])])
    bed = ctx.extras.get("stiffness_bed_lambda")
    res["tables"].append(dict(
        title="Tangential friction: measured stability (cluster of touching grains, lambda = lambda_max)",
        columns=["variant", "largest stable lambda dt", "smallest unstable", "theory", "default dt: lambda dt",
                 "default stable"],
        rows=trows))
    if bed:
        res["tables"].append(dict(
            title="Settled drum bed (stiffness case, x1): lambda_max x default dt",
            columns=["rotation", "lambda_max (1/s)", "lambda dt at the default dt", "lagged/predicted limit",
                     "predicted_all limit"],
            rows=[[k.replace("rotation_", ""), fmt(v["lambda_max"], 4), fmt(v["lambda_dt_default"]), "2", "1"]
                  for k, v in bed.items()]))
    pa = [t for t in th.values() if t["estimate"] == "predicted_all"]
    ratios = [abs(l / p) for l, p in err_pairs if p]
    gain = (f"at the default dt {fmt(min(ratios), 2)}-{fmt(max(ratios), 2)} x smaller error than 'lagged', "
            "for the same per-step cost" if ratios else "'lagged' not run at this level")
    verdict = ("The default 'predicted' is justified: second-order restitution (" + gain + ") and, since "
               "its tangential law uses the lagged velocity, the same friction stability limit "
               "lambda dt < 2 as 'lagged'.")
    if pa:
        verdict += (f" 'predicted_all' is refuted: its friction becomes unstable already at lambda dt "
                    f"~ {fmt(pa[0]['smallest_unstable_lambda_dt'], 2)} (theory 1), i.e. at half the step.")
    res["notes"] += [verdict,
                     "material.time_step_limits halves the tangential limits for 'predicted_all' "
                     "(1/lambda instead of 2/lambda), so its default dt is half the others' with rotation.",
                     "Caveat on the default dt with rotation: a single contact sits at lambda dt = 1 by "
                     "construction (SAFETY_TANGENTIAL = 0.5), but a grain's contacts add up; see the "
                     "friction and stiffness cases for lambda_max of real clusters and beds."]
    res["headline"] = head
    res["headline_text"] = text + [dict(text="integrator verdict: " + verdict, key=None, value=None)]
    res["data"] = dict(thresholds=th, bed_lambda=bed)
    return res
