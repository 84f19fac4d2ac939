"""The calibration check: does the reference model's image, registered on the measured average,
confirm the stated pixel size, injector and spray axis?"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mitsuspray.compare.calibration import CALIBRATION_TOLERANCE, Calibration, to_measurement_grid
from mitsuspray.compare.registration import register

__all__ = ["REG_MAX_NRMSE", "REG_SCALE_RANGE", "REG_MIN_GAIN", "registration_problem", "principal_axis",
           "axis_hypotheses", "calibration_check", "LENGTH_HINT_FACTOR", "pixel_size_hint"]


#: A registration is usable when its fit leaves at most this NRMSE (least-squares gain: 1 means
#: the model explains nothing of the measured image; the test renders fit at 0.02-0.1, a wrong
#: spray axis left 0.99), its scale lies in :data:`REG_SCALE_RANGE`, its fitted injector in the
#: frame, and a fit beyond the tolerances lowers the NRMSE to under :data:`REG_MIN_GAIN` x the
#: unmoved one (chosen).
REG_MAX_NRMSE = 0.5
REG_SCALE_RANGE = (0.5, 2.0)
REG_MIN_GAIN = 0.8


#: A measured spray longer or shorter than the model's (or the CFD's) by more than this factor at
#: the stated pixel size is blamed on the pixel size in the messages (chosen: the models' and the
#: CFD's penetrations differ from a measurement by tens of per cent, a wrong scale by more).
LENGTH_HINT_FACTOR = 1.25


def pixel_size_hint(ratio: float, cal: Calibration, what: str, measured_at_edge: bool = False,
                    other_at_edge: bool = False) -> str:
    """A sentence naming the pixel size when ``ratio`` (measured spray length / ``what``'s, both at
    the stated pixel size) is off by more than :data:`LENGTH_HINT_FACTOR`; "" when it is not.

    A tip at the frame edge makes that length a lower bound: the measured one's makes ``ratio``
    one too (only a long spray counts), the other's an upper bound (only a short one counts)."""
    if not (np.isfinite(ratio) and ratio > 0) or 1.0 / LENGTH_HINT_FACTOR <= ratio <= LENGTH_HINT_FACTOR:
        return ""
    if (measured_at_edge and other_at_edge) or (measured_at_edge and ratio < 1.0) or (other_at_edge and ratio > 1.0):
        return ""
    bound = " at least" if measured_at_edge else " at most" if other_at_edge else ""
    px = cal.pixel_size_m
    fit = f"{px / ratio * 1e3:.4g} mm" + (" or less" if measured_at_edge else " or more" if other_at_edge else "")
    return (f"the measured spray is{bound} {ratio:.3g} x as long as {what} at the stated pixel size: the "
            f"pixel size is the likely cause ({fit} would match the lengths); check {cal.names['pixel_size_m']}")


def registration_problem(r: dict, cal: Calibration, shape=None) -> str:
    """Why the registration ``r`` (:func:`register`'s result) says nothing of the calibration,
    or "" when it is usable (see :data:`REG_MAX_NRMSE`)."""
    scale, sh = r["scale"], r["shift_px"]
    a, b = r.get("nrmse_after", float("nan")), r.get("nrmse_before", float("nan"))
    if not (np.isfinite(scale) and np.isfinite(sh).all() and np.isfinite(a)):
        return "the registration failed (a blank image)"
    if a > REG_MAX_NRMSE:
        return (f"the best fit leaves NRMSE {a:.2f} (usable up to {REG_MAX_NRMSE:g}): the {{ref}} image does "
                "not match the measured one")
    lo, hi = REG_SCALE_RANGE
    if not lo <= scale <= hi:
        return f"the fitted scale {scale:.3g} lies outside {lo:g}..{hi:g}"
    if shape is not None:
        rr, cc = cal.injector_px[0] + sh[0], cal.injector_px[1] + sh[1]
        if not (0.0 <= rr <= shape[0] and 0.0 <= cc <= shape[1]):
            return (f"the fitted injector (row {rr:.1f}, col {cc:.1f}) lies outside the {shape[1]}x{shape[0]} px "
                    "frame")
    tol = CALIBRATION_TOLERANCE
    moved = abs(scale - 1.0) > tol["scale"] or float(np.hypot(*sh)) > tol["shift_px"]
    if moved and not a < REG_MIN_GAIN * b:
        return f"the fit is no better than none (NRMSE {b:.2f} unmoved, {a:.2f} fitted)"
    return ""


def principal_axis(img: np.ndarray, mask, injector_px) -> tuple[float, float] | None:
    """Unit (d_row, d_col) of the measured spray: the principal direction of the intensity in
    ``mask`` about the injector (second moments), pointing away from it; None without a region."""
    if mask is None or not mask.any():
        return None
    idx = np.argwhere(mask)
    w = np.clip(img[mask], 0.0, None)
    if not w.sum() > 0:
        return None
    d = idx + 0.5 - np.asarray(injector_px, float)
    m = (d * w[:, None]).T @ d / w.sum()
    v = np.linalg.eigh(m)[1][:, -1]
    if float(w @ (d @ v)) < 0:
        v = -v
    return float(v[0]), float(v[1])


def axis_hypotheses(store: list, cal: Calibration, shape, smooth_px: float, reference, stated: dict) -> dict:
    """Register the reference image laid along other spray axes -- the four pixel directions and
    the measured principal axis of each time -- and, when one fits (usable, NRMSE under
    :data:`REG_MIN_GAIN` x the stated axis's), the check naming the axis; else ``stated``."""
    a0 = np.array(cal.axis_px)
    hyps: list[np.ndarray] = []
    for h in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] + [x[4] for x in store if x[4] is not None]:
        h = np.asarray(h, float) / np.hypot(*h)
        if float(h @ a0) > math.cos(math.radians(5.0)) or any(float(h @ g) > math.cos(math.radians(5.0))
                                                             for g in hyps):
            continue
        hyps.append(h)
    stated_nrmse = float(np.median([r["nrmse_after"] for r in stated.get("per_time", [])] or [np.nan]))
    best = None
    for h in hyps:
        cal_h = replace(cal, axis_px=(float(h[0]), float(h[1])))
        regs = [register(mean_img, to_measurement_grid(canon, cal_h, gm, shape), cal.injector_px,
                         smooth_px=smooth_px) for _, mean_img, canon, gm, _ in store]
        if any(registration_problem(r, cal_h, shape) for r in regs):
            continue
        score = float(np.median([r["nrmse_after"] for r in regs]))
        if best is None or score < best[0]:
            best = (score, h, regs)
    if best is None or not (best[0] < REG_MIN_GAIN * stated_nrmse or not np.isfinite(stated_nrmse)):
        return stated
    score, h, regs = best
    n = cal.names
    msg = (f"calibration check: the spray runs along ({h[0]:+.3f}, {h[1]:+.3f}) (d_row, d_col), not the "
           f"stated ({a0[0]:+.3f}, {a0[1]:+.3f}): the {reference} image fits it with NRMSE {score:.2f}, the "
           f"stated axis with {stated_nrmse:.2f}; check {n['axis_px']} (penetrations and cone angles here are "
           "measured along the stated axis; pixel size and injector are checked once the axis is right)")
    out = dict(stated)
    out.update(status="axis", suspect=True, usable=True, axis_suspect=True, scale_suspect=False,
               shift_suspect=False, suggested_axis_px=[float(h[0]), float(h[1])], axis_nrmse=score,
               stated_axis_nrmse=stated_nrmse, axis_per_time=[{"time_s": x[0], **r} for x, r in zip(store, regs)],
               message=msg)
    out.pop("suggested_pixel_size_m", None)
    out.pop("suggested_injector_px", None)
    return out


def calibration_check(reg_rows: list[dict], cal: Calibration, reference, shape=None) -> dict:
    if not reg_rows:
        return {"reference": reference, "suspect": False, "usable": False, "status": "not checked",
                "message": ("calibration not checked: no image model to register on the measurement (add "
                            "render_quick or render to the models); the pixel size and the injector are as stated")}
    for r in reg_rows:
        r["problem"] = registration_problem(r, cal, shape).replace("{ref}", str(reference))
    scales = np.array([r["scale"] for r in reg_rows])
    shifts = np.array([r["shift_px"] for r in reg_rows])
    ok = np.array([not r["problem"] for r in reg_rows])
    if not ok.any():
        why = "; ".join(f"t = {r['time_s']:g} s: {r['problem']}" for r in reg_rows)
        # a scale beyond what the registration searches still shows in the tip lengths
        tips = np.array([r.get("tip_ratio", float("nan")) for r in reg_rows], float)
        tip = float(np.median(tips[np.isfinite(tips)])) if np.isfinite(tips).any() else float("nan")
        hint = pixel_size_hint(tip, cal, f"the {reference} image's", any(r.get("measured_at_edge") for r in reg_rows),
                               any(r.get("reference_at_edge") for r in reg_rows))
        out = {"reference": reference, "suspect": False, "usable": False, "status": "not usable",
               "per_time": reg_rows, "tolerance": dict(CALIBRATION_TOLERANCE), "tip_ratio": tip,
               "pixel_size_likely": bool(hint),
               "message": (f"calibration check not usable: the {reference} image does not register on the "
                           f"measurement ({why}); "
                           + (f"{hint}" if hint else "neither the pixel size nor the injector is checked"))}
        if hint:
            out["suggested_pixel_size_m"] = cal.pixel_size_m / tip
        return out
    scale = float(np.median(scales[ok]))
    shift = np.median(shifts[ok], axis=0)
    tol = CALIBRATION_TOLERANCE
    bad_scale = abs(scale - 1.0) > tol["scale"]
    bad_shift = float(np.hypot(*shift)) > tol["shift_px"]
    n = cal.names
    parts = []
    # a wrong pixel size magnifies the whole spray about the injector, its tip included; a
    # registration scale that the tips do not share comes from the brightness distribution
    # the tips of the times that registered only: a time that did not (a wrong label, a wrong
    # pixel size there) says nothing of the others' sizes
    tips = np.array([r.get("tip_ratio", float("nan")) for r in reg_rows if not r["problem"]], float)
    tip = float(np.median(tips[np.isfinite(tips)])) if np.isfinite(tips).any() else float("nan")
    unsupported = bad_scale and np.isfinite(tip) and abs(tip - 1.0) < 0.5 * abs(scale - 1.0)
    if unsupported:  # the shift is fitted with that scale: neither says anything of calibration
        bad_scale = bad_shift = False
        parts_note = (f"; the registration's scale {scale:.3f} and shift are no calibration error: the "
                      f"measured tip is {tip:.3f} x the {reference} image's, so the images differ in "
                      "how the light is spread over the spray, not in size")
    else:
        parts_note = ""
    if bad_scale:
        parts.append(f"the measured spray is {scale:.3f} x the {reference} image's size about the "
                     f"injector (pixel size {cal.pixel_size_m * 1e3:.4g} mm would be "
                     f"{cal.pixel_size_m / scale * 1e3:.4g} mm if the model were right; check "
                     f"{n['pixel_size_m']})")
    if bad_shift:
        parts.append(f"the measured spray is shifted by ({shift[0]:+.1f}, {shift[1]:+.1f}) px (rows, cols) "
                     f"from the {reference} image (injector at ({cal.injector_px[0] + shift[0]:.1f}, "
                     f"{cal.injector_px[1] + shift[1]:.1f}) px instead of the stated "
                     f"({cal.injector_px[0]:g}, {cal.injector_px[1]:g}); check {n['injector_px']})")
    msg = ("calibration check: " + "; ".join(parts) + f" (median over {int(ok.sum())} time(s); a "
           "model that is uniformly too long, too wide or displaced looks the same at one time, a "
           "calibration error shows at every time and for every model)") if parts else (
        f"calibration check passed: scale {scale:.3f}, shift ({shift[0]:+.1f}, {shift[1]:+.1f}) px "
        f"(tolerance {tol['scale']:g}, {tol['shift_px']:g} px)")
    msg += parts_note
    if not ok.all():
        msg += (" (registration not usable at " + "; ".join(f"t = {r['time_s']:g} s: {r['problem']}"
                                                             for r in reg_rows if r["problem"]) + ")")
    return {"reference": reference, "scale": scale, "shift_px": [float(shift[0]), float(shift[1])],
            "status": "suspect" if bad_scale or bad_shift else "passed", "usable": True,
            "per_time": reg_rows, "suspect": bool(bad_scale or bad_shift), "scale_suspect": bool(bad_scale),
            "shift_suspect": bool(bad_shift), "suggested_pixel_size_m": cal.pixel_size_m / scale,
            "suggested_injector_px": [cal.injector_px[0] + float(shift[0]), cal.injector_px[1] + float(shift[1])],
            "tolerance": dict(tol), "message": msg, "tip_ratio": tip, "scale_unsupported_by_tip": bool(unsupported)}
