"""What a comparison returns and writes: :class:`CompareResult`, compare.csv/json and report.md."""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mitsuspray.compare import figures as _fig
from mitsuspray._files import atomic_write_text
from mitsuspray.compare.measurement import Measurement

__all__ = ["CompareResult", "ROW_COLUMNS", "csv_text", "jsonable", "write_outputs", "fmt", "report_md"]


@dataclass(eq=False)
class CompareResult:
    """What :func:`compare` produced: rows (compare.csv), shot rows (shots.csv), the
    calibration check, the images and measurements per time, the files written."""

    rows: list[dict]
    shot_rows: list[dict]
    calibration_check: dict
    images: dict = field(default_factory=dict)  # time -> {source: image on the measurement grid}
    measurements: dict = field(default_factory=dict)  # time -> {source: SprayMeasurement}
    files: dict = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)

    def row(self, time_s: float, source: str) -> dict:
        for r in self.rows:
            if r["source"] == source and abs(r["time_s"] - time_s) <= 1e-12 + 1e-9 * abs(time_s):
                return r
        raise KeyError(f"no row for t = {time_s:g} s, {source!r}")


ROW_COLUMNS = ("time_s", "cfd_time_s", "source", "penetration_m", "penetration_u_m",
               "penetration_u_stat_m", "penetration_shot_std_m", "cone_angle_deg", "cone_angle_u_deg",
               "cone_angle_shot_std_deg",
               "n_shots", "model_penetration_u_m", "model_penetration_u_res_m", "model_penetration_u_noise_m",
               "model_penetration_u_cfd_m", "model_cone_angle_u_deg", "model_cone_angle_u_res_deg",
               "model_cone_angle_u_noise_deg", "model_cone_angle_u_cfd_deg", "calibration_failed", "penetration_dev_m",
               "penetration_dev_rel", "penetration_z", "cone_angle_dev_deg",
               "cone_angle_z", "nrmse", "reg_scale", "reg_shift_row_px", "reg_shift_col_px",
               "saturated_shots", "boundary_found", "flag")



def csv_text(rows: list[dict], columns) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def jsonable(o):
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    return o


#: The files :func:`write_outputs` writes into its folder.
COMPARE_FILES = ("compare.csv", "shots.csv", "compare_images.png", "compare_penetration.png", "compare.json",
                 "report.md")


def write_outputs(result: CompareResult, out: Path, measurement: Measurement, models, reference,
                   figures: bool, *, command: str, seconds: float, analysis: dict,
                   cli_overrides: dict | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    files["csv"] = str(atomic_write_text(out / "compare.csv", csv_text(result.rows, ROW_COLUMNS)))
    files["shots_csv"] = str(atomic_write_text(out / "shots.csv", csv_text(
        result.shot_rows, ("time_s", "shot", "file", "penetration_m", "cone_angle_deg", "saturated_px",
                           "max_counts", "boundary_found", "flag"))))
    if figures:
        files["images_png"] = str(_fig.images_figure(result, measurement.calibration, out / "compare_images.png"))
        files["penetration_png"] = str(_fig.penetration_figure(result, out / "compare_penetration.png"))
    summary = {"command": command, "cli_overrides": dict(cli_overrides or {}),
               "seconds": seconds, "measurement": measurement.source,
               "calibration": measurement.calibration.to_dict(), "models": list(models),
               "reference": reference, "analysis": analysis,
               "background": str(measurement.background) if measurement.background else None,
               "calibration_check": result.calibration_check, "flags": result.flags,
               "rows": result.rows}
    files["json"] = str(atomic_write_text(out / "compare.json", json.dumps(jsonable(summary), indent=1)))
    files["report"] = str(atomic_write_text(out / "report.md", report_md(result, measurement, models, analysis,
                                                                      command, files)))
    result.files = files


def fmt(v, scale=1.0, nd=2):
    return "n/a" if v is None or not np.isfinite(v) else f"{v * scale:.{nd}f}"


def report_md(result: CompareResult, measurement: Measurement, models, analysis, command, files) -> str:
    cal = measurement.calibration
    lines = ["# CFD against measurement", ""]
    if command:
        lines += [f"`{command}`", ""]
    lines += [f"Measurement: {measurement.source}; calibration: pixel {cal.pixel_size_m * 1e3:.4g} mm, "
              f"injector at (row {cal.injector_px[0]:g}, col {cal.injector_px[1]:g}), axis "
              f"({cal.axis_px[0]:.3f}, {cal.axis_px[1]:.3f}) (d_row, d_col)"
              + (", mirrored" if cal.mirrored else "") + ".",
              f"Background: {measurement.background or 'none (median of each shot border subtracted)'}.",
              f"Analysis (same for every image): threshold {analysis['threshold']!s}"
              + ("" if isinstance(analysis["threshold"], str) else
                 " counts for the shots, the models at the same fraction of their own peak (flags)")
              + (f" (fraction {analysis['fraction']:g})" if analysis['fraction'] is not None else "")
              + f", Gaussian blur sigma {analysis['smooth_px']:g} px.", ""]
    if result.flags:
        lines += ["## Flags", ""] + [f"- {f}" for f in result.flags] + [""]
    lines += ["## Calibration check", "", result.calibration_check.get("message", ""), ""]
    lines += ["## Penetration and cone angle", "",
              "Measured: the ensemble average of the shots. u = sqrt(u_stat^2 + (pixel/sqrt 12)^2), u_stat "
              "the standard deviation over bootstrap resamples of the shots, the second term one pixel's "
              "resolution; the background frame's own noise is not in u. Shot std: the scatter of "
              "single-shot values. z = (model - measured) / sqrt(u^2 + u_model^2); u_model = sqrt(res^2 + "
              "noise^2 + CFD^2): res one pixel's resolution of the model's image, noise the model's own "
              "sampling noise (a render: from two independent halves of its samples; 0 for a deterministic "
              "model), CFD the stated uncertainty of the CFD if given. |z| > 2 means the model's difference "
              "exceeds both uncertainties. When the calibration check fails, z is not given: the deviation "
              "then holds the calibration's error.", "",
              "| t (ms) | source | penetration (mm) | ± u (mm) | shot std (mm) | u_model (mm): res, noise, CFD "
              "| dev (%) | z | cone (deg) | ± u (deg) | u_model (deg): res, noise, CFD | z cone | flag |",
              "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in result.rows:
        model = r["source"] != "measurement"
        z, zc = fmt(r["penetration_z"], 1, 1), fmt(r["cone_angle_z"], 1, 1)
        if r.get("calibration_failed"):
            z = zc = "n/a (calibration failed)"
        up = (f"{fmt(r['model_penetration_u_m'], 1e3, 3)}: {fmt(r['model_penetration_u_res_m'], 1e3, 3)}, "
              f"{fmt(r['model_penetration_u_noise_m'], 1e3, 3)}, {fmt(r['model_penetration_u_cfd_m'], 1e3, 3)}"
              if model else "")
        uc = (f"{fmt(r['model_cone_angle_u_deg'], 1, 2)}: {fmt(r['model_cone_angle_u_res_deg'], 1, 2)}, "
              f"{fmt(r['model_cone_angle_u_noise_deg'], 1, 2)}, {fmt(r['model_cone_angle_u_cfd_deg'], 1, 2)}"
              if model else "")
        lines.append(f"| {r['time_s'] * 1e3:.3g} | {r['source']} | {fmt(r['penetration_m'], 1e3)} | "
                     f"{fmt(r['penetration_u_m'], 1e3)} | {fmt(r['penetration_shot_std_m'], 1e3)} | {up} | "
                     f"{fmt(r['penetration_dev_rel'], 100, 1)} | {z} | "
                     f"{fmt(r['cone_angle_deg'], 1, 1)} | {fmt(r['cone_angle_u_deg'], 1, 1)} | {uc} | "
                     f"{zc} | {r['flag']} |")
    lines += ["", "## Files", ""] + [f"- `{Path(v).name}`" for k, v in files.items() if k != "report"]
    if "images_png" in files:
        lines += ["", "![images](compare_images.png)", "", "![penetration](compare_penetration.png)"]
    return "\n".join(lines) + "\n"
