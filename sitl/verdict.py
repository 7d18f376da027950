"""The verdict of a simulated flight: what the flight stack said, checked
against the simulator's truth.

One of ``completed``, ``aborted``, ``lost_control``, ``link_failsafe``
(SPEC: ``verdict`` and ``verdict_reason`` in the summary).  The flight
stack's own view comes first (the app's status over a link; in process, the
same loss-of-control kernel the app runs, over the recorded flight).  The
truth can only make it worse: a flight the stack calls complete has lost
control if the true vehicle left the attitude envelope, left the scenario's
box, hit the ground (within GROUND_ZONE_M of it, faster than
``IMPACT_SPEED_M_S`` downwards) or has a non-finite state.
"""
from __future__ import annotations

import numpy as np

from offboard.control.records import MEASURED, all_finite
from offboard.safety import LossOfControl

COMPLETED, ABORTED, LOST_CONTROL, LINK_FAILSAFE = "completed", "aborted", "lost_control", "link_failsafe"
VERDICTS = (COMPLETED, ABORTED, LOST_CONTROL, LINK_FAILSAFE)

GROUND_ZONE_M = 0.3        # m: CoM this close to the ground plane (z = 0, NED) ...
IMPACT_SPEED_M_S = 2.0     # ... moving down faster than this is a ground impact (a free fall from 0.2 m)

# the app's status -> verdict
_FROM_APP = {"completed": COMPLETED, "aborted": ABORTED, "refused": ABORTED, "error": ABORTED,
             "failsafe": LINK_FAILSAFE, "lost_control": LOST_CONTROL}


def truth_loss_of_control(cfg, sc, t: np.ndarray, truth: np.ndarray) -> tuple[int, str]:
    """(row, reason) of the first truth sample (TRUTH rows) that shows a
    vehicle out of control, (-1, '') if none."""
    if truth.shape[0] == 0:
        return -1, ""
    st = truth["state"]
    pos, vel, q = st["position"], st["velocity"], st["q"]
    impact = (pos[:, 2] > -GROUND_ZONE_M) & (vel[:, 2] > IMPACT_SPEED_M_S)
    # the same envelope and box as the app's detector, on the true state
    det = LossOfControl(cfg.safety, sc, float(t[1] - t[0]) if t.size > 1 else 1.0)
    x = np.zeros(truth.shape[0], MEASURED)
    if all_finite(truth):             # the usual flight: one pass tells
        bad = np.zeros(truth.shape[0], bool)
        x["position"], x["q"], x["velocity"] = pos, q, vel
    else:
        bad = ~np.all(np.isfinite(pos), axis=1) | ~np.all(np.isfinite(vel), axis=1) | ~np.all(np.isfinite(q), axis=1)
        x["position"], x["q"], x["velocity"] = np.nan_to_num(pos), np.nan_to_num(q), np.nan_to_num(vel)
        x["q"][:, 0] = np.where(bad, 1.0, x["q"][:, 0])
    k_det, why_det = det.first(x, np.zeros(truth.shape[0]))
    k_imp = int(np.argmax(impact)) if np.any(impact) else -1
    k_bad = int(np.argmax(bad)) if np.any(bad) else -1
    cands = [(k, w) for k, w in ((k_det, why_det),
                                 (k_imp, f"ground impact at {vel[k_imp, 2]:.1f} m/s" if k_imp >= 0 else ""),
                                 (k_bad, "the true state is not finite"))
             if k >= 0]
    if not cands:
        return -1, ""
    k, why = min(cands)
    return k, f"{why} at t = {t[k]:.2f} s (truth)"


def flight_verdict(cfg, sc, rec, n: int, app_status: str | None = None, app_message: str = "") -> dict:
    """``verdict``, ``verdict_reason`` (and when control was lost, ``t``) of a
    flight of ``n`` recorded periods; ``app_status`` None: flown in process."""
    t = rec.view("t")[:n]
    verdict, reason = COMPLETED, ""
    if app_status is not None:
        verdict = _FROM_APP.get(app_status, ABORTED)
        reason = "" if verdict == COMPLETED else app_message
    else:
        det = LossOfControl(cfg.safety, sc, float(t[1] - t[0]) if t.size > 1 else 1.0)
        k, why = det.first(rec.view("meas")[:n], rec.view("out")["rotors"]["saturation"][:n])
        if k >= 0:
            verdict, reason = LOST_CONTROL, f"{why} at t = {t[k]:.2f} s"
    if verdict in (COMPLETED, LINK_FAILSAFE, ABORTED):
        k, why = truth_loss_of_control(cfg, sc, t, rec.view("truth")[:n])
        if k >= 0 and verdict != LOST_CONTROL:
            verdict, reason = LOST_CONTROL, why + (f"; the flight stack said: {app_status}" if app_status and
                                                   app_status != "completed" else "")
    return {"verdict": verdict, "verdict_reason": reason}


def verdict_line(summary: dict) -> str:
    """The one line a script can rely on: ``verdict: completed`` or
    ``verdict: lost control (why)``."""
    v = summary.get("verdict", COMPLETED)
    why = summary.get("verdict_reason") or ""
    return f"verdict: {v.replace('_', ' ')}" + (f" ({why})" if why and v != COMPLETED else "")
