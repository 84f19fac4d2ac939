"""Text outputs of the validation study: CSV tables, the summary per model, the findings in
words and ``report.md``."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Sequence

import numpy as np

from mitsuspray import models as _models
from mitsuspray._files import atomic_write_text
from mitsuspray._text import num as _num
from mitsuspray._text import pct as _pct
from mitsuspray.analysis import LIQUID_LENGTH_RULE

__all__ = ["write_csv", "summarise", "findings", "reference_floor", "write_markdown"]


# -------------------------------------------------------------------------- file output
def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "nan" if not np.isfinite(v) else repr(float(v))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return "" if v is None else str(v)


def write_csv(path, rows: Sequence[dict], columns: Sequence[str] | None = None) -> Path:
    """Write rows (dicts) as CSV, leading columns first; atomically."""
    path = Path(path)
    cols = list(columns or [])
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in cols])
    atomic_write_text(path, buf.getvalue())
    return path


# ------------------------------------------------------------------------------ summary
def _nanmean(v):
    v = np.asarray([x for x in v if x is not None], float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _nanmax(v):
    v = np.asarray([x for x in v if x is not None], float)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else float("nan")


def summarise(rows: Sequence[dict], regions: Sequence[dict], reference: str | None = None) -> dict:
    """Per model: mean seconds, mean/max |penetration deviation|, NRMSE, SSIM, region ratios;
    cone-angle differences against ``reference`` (default: the registry's reference); for a
    model whose rows hold ``seed_to_seed_*`` numbers (the reference's second render), their
    means (``seed_to_seed_nrmse_mean``, ...) and ``seed_to_seed_n``, the snapshots they are over."""
    reference = _models.reference() if reference is None else reference
    out = {}
    for model in dict.fromkeys(r["model"] for r in rows):
        rs = [r for r in rows if r["model"] == model]
        dev = [r.get("penetration_dev") for r in rs]
        s = {"n": len(rs), "seconds": _nanmean([r["seconds"] for r in rs]),
             "dev_mean": _nanmean(dev), "abs_dev_mean": _nanmean(np.abs(np.asarray(dev, float))),
             "abs_dev_max": _nanmax(np.abs(np.asarray(dev, float))),
             "nrmse_mean": _nanmean([r.get("nrmse") for r in rs]),
             "ssim_mean": _nanmean([r.get("ssim") for r in rs]),
             "nrmse_abs_mean": _nanmean([r.get("nrmse_abs") for r in rs]),
             "found": sum(bool(r.get("boundary_found")) for r in rs)}
        s["one_minus_ssim"] = 1.0 - s["ssim_mean"] if np.isfinite(s["ssim_mean"]) else float("nan")
        s["liquid_length"] = all(r.get("threshold_rule") == LIQUID_LENGTH_RULE for r in rs)
        s["cone_mean_deg"] = _nanmean([r.get("cone_angle_deg") for r in rs])
        ref = {r["time_s"]: r.get("cone_angle_deg") for r in rows if r["model"] == reference}
        s["cone_diff_mean_deg"] = _nanmean([r.get("cone_angle_deg", np.nan) - ref[r["time_s"]]
                                            for r in rs if r["time_s"] in ref and ref[r["time_s"]] is not None])
        # a render's own floor (the reference's second render with another seed), where measured
        for k in dict.fromkeys(k for r in rs for k in r if k.startswith("seed_to_seed_")):
            if k != "seed_to_seed_second_seed":
                s[f"{k}_mean"] = _nanmean([r.get(k) for r in rs])
        if "seed_to_seed_nrmse_mean" in s:
            s["seed_to_seed_n"] = int(sum(np.isfinite(float(r.get("seed_to_seed_nrmse", np.nan))) for r in rs))
            s["seed_to_seed_penetration_abs_dev_mean"] = _nanmean(
                np.abs(np.asarray([r.get("seed_to_seed_penetration_dev", np.nan) for r in rs], float)))
        rg = [g for g in regions if g["model"] == model]
        for k in ("core", "edge", "tip", "outside", "scale", "lsq_scale", "total_ratio"):
            s[f"region_{k}"] = _nanmean([g.get(k) for g in rg])
        out[model] = s
    return out


def findings(summary: dict, shares: dict | None, reference: str | None = None) -> list[str]:
    """The findings in plain sentences, computed from the numbers (nothing hard-coded).

    The rankings cover the registry's ``shortcut`` models (and the ``cfd`` ones for the
    penetration); then each model that was run adds its own sentences (its ``findings`` hook)."""
    reference = _models.reference() if reference is None else reference
    lines = []
    if reference not in summary:
        return [f"The reference model `{reference}` was not run; no deviations can be stated."]
    shortcuts = [m for m in _models.names(family="shortcut") if m in summary
                 and np.isfinite(summary[m]["abs_dev_mean"])]
    cand = shortcuts + [m for m in _models.names(family="cfd") if m in summary
                        and np.isfinite(summary[m]["abs_dev_mean"]) and not summary[m].get("liquid_length")]
    if cand:
        best = min(cand, key=lambda m: summary[m]["abs_dev_mean"])
        order = sorted(cand, key=lambda m: summary[m]["abs_dev_mean"])
        lines.append(
            f"**Penetration:** closest to the converged render is `{best}` (mean |deviation| "
            f"{_pct(summary[best]['abs_dev_mean'])}, max {_pct(summary[best]['abs_dev_max'])}); ranking: "
            + ", ".join(f"`{m}` {_pct(summary[m]['abs_dev_mean'])}" for m in order) + ".")
    cone_c = [m for m in shortcuts + list(_models.names(family="cfd"))
              if m in summary and np.isfinite(summary[m]["cone_diff_mean_deg"])
              and not summary[m].get("liquid_length")]
    if cone_c and np.isfinite(summary[reference]["cone_mean_deg"]):
        lines.append(
            "**Cone angle** (included angle at half the penetration; "
            f"render {summary[reference]['cone_mean_deg']:.1f} deg "
            "on average): mean difference from the render " + ", ".join(
                f"`{m}` {summary[m]['cone_diff_mean_deg']:+.1f} deg" for m in cone_c) + ".")
    img_c = [m for m in shortcuts if np.isfinite(summary[m]["nrmse_mean"])]
    floor = reference_floor(summary, reference)
    if img_c:
        best_i = min(img_c, key=lambda m: summary[m]["nrmse_mean"])
        lines.append(
            f"**Image:** closest image is `{best_i}` (NRMSE {_num(summary[best_i]['nrmse_mean'])}, SSIM "
            f"{_num(summary[best_i]['ssim_mean'])}); "
            + ", ".join(f"`{m}` NRMSE {_num(summary[m]['nrmse_mean'])} / SSIM {_num(summary[m]['ssim_mean'])}"
                        for m in img_c) + "." + (f" The reference against itself with another seed: NRMSE "
                                                 f"{_num(floor['nrmse'])}, SSIM {_num(floor['ssim'], '.4f')}."
                                                 if floor else ""))
    for m in shortcuts:
        s = summary[m]
        parts = []
        for reg, what in (("core", "dense core"), ("edge", "edge"), ("tip", "sparse tip")):
            v = s.get(f"region_{reg}")
            if np.isfinite(v) and abs(v - 1) > 0.2:
                parts.append(f"{what} {'too bright' if v > 1 else 'too dark'} (x{v:.2f})")
        out = s.get("region_outside")
        if np.isfinite(out) and out > 0.05:
            parts.append(f"light outside the rendered spray ({_pct(out, 0)} of the spray's signal)")
        sign = s["dev_mean"]
        if np.isfinite(sign) and abs(sign) > 0.05:
            parts.append(f"penetration {'over' if sign > 0 else 'under'}estimated by {_pct(abs(sign))} on average")
        if parts:
            lines.append(f"**Where `{m}` fails** (its light scaled to the render's inside the rendered spray): "
                         + "; ".join(parts) + ".")
        else:
            lines.append(f"`{m}`: within 20 % of the render in core, edge and tip (scaled to the render's light).")
    for spec in _models.specs():
        if spec.findings is not None and spec.name in summary:
            lines.extend(spec.findings(summary, reference))
    if shares:
        big = shares.get("large_threshold_m", np.nan) * 1e6
        lines.append(
            f"**Large droplets** (the largest {_pct(shares.get('large_parcel_fraction', np.nan), 0)} of parcels, "
            f"d >= {big:.0f} um; D32 = {shares.get('d32_m', np.nan) * 1e6:.1f} um) carry this share of each "
            "model's signal at the image time (incoherent = the render's single-scattering weighting): "
            + ", ".join(f"`{m}` {_pct(shares[m])}" for m in _models.names()
                        if m in shares and np.isfinite(shares[m])) + ".")
    return lines


def reference_floor(summary: dict, reference: str | None = None) -> dict | None:
    """The reference's seed-to-seed numbers from ``summary`` (means over snapshots): ``nrmse``,
    ``ssim``, ``pixel_noise`` (fraction), ``penetration_dev`` (mean |.|, fraction), ``n``
    (snapshots); None where they were not measured."""
    reference = _models.reference() if reference is None else reference
    s = summary.get(reference, {})
    if not s.get("seed_to_seed_n"):
        return None
    return {"nrmse": s["seed_to_seed_nrmse_mean"], "ssim": s["seed_to_seed_ssim_mean"],
            "pixel_noise": s.get("seed_to_seed_pixel_noise_frac_mean", float("nan")),
            "penetration_dev": s.get("seed_to_seed_penetration_abs_dev_mean", float("nan")),
            "n": s["seed_to_seed_n"]}


def write_markdown(path, summary: dict, rows, shares, files: dict, meta: dict, sections=()) -> Path:
    """``report.md``: the models, the findings, speed against error, each model's own sections
    (``sections``: (ReportTable, its rows) pairs), the figures and the per-snapshot numbers."""
    L = []
    L.append("# Validation: shortcut models against the converged render\n")
    L.append(f"Case: `{meta.get('case')}`; scene: `{meta.get('scene')}`; {meta.get('n_snapshots')} snapshot(s) "
             f"({meta.get('times_ms')} ms); models: {', '.join(f'`{m}`' for m in meta.get('models', []))}.  ")
    L.append(f"Generated by `{meta.get('command')}` in {meta.get('seconds', float('nan')):.0f} s on this machine "
             f"({meta.get('cpu')}).\n")
    L.append("Every image is analysed with the same rule: " + meta.get("analysis", "") + "\n")
    L.append("## Models (and which parcels each one includes)\n")
    L.append("| model | what it computes | parcels |")
    L.append("|---|---|---|")
    for name in meta.get("models", ()):
        spec = _models.get(name)
        L.append(f"| `{name}` | {spec.description} | {spec.parcels} |")
    L.append("")
    L.append("## Findings\n")
    for line in findings(summary, shares):
        L.append(f"- {line}")
    L.append("")
    L.append(f"## Speed against error (means over snapshots; errors relative to `{_models.reference()}`)\n")
    L.append("| model | s / snapshot | mean dev. | mean abs dev. | max abs dev. | cone angle (deg) | NRMSE | SSIM "
             "| NRMSE abs | core | edge | tip | boundary found |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for m, s in summary.items():
        if s.get("liquid_length"):
            continue
        L.append(f"| `{m}` | {_num(s['seconds'])} | {_pct(s['dev_mean'])} | {_pct(s['abs_dev_mean'])} | "
                 f"{_pct(s['abs_dev_max'])} | {_num(s['cone_mean_deg'], '.1f')} | {_num(s['nrmse_mean'])} | "
                 f"{_num(s['ssim_mean'])} | "
                 f"{_num(s['nrmse_abs_mean'])} | {_num(s['region_core'], '.2f')} | {_num(s['region_edge'], '.2f')} | "
                 f"{_num(s['region_tip'], '.2f')} | {s['found']}/{s['n']} |")
    L.append("")
    ref = _models.reference()
    floor = reference_floor(summary, ref)
    if floor is not None:
        L.append(f"**Reference seed-to-seed** (the floor under every model's image error): `{ref}` rendered a "
                 "second time per snapshot with another seed (the run's seed + 2^31, the same settings) and "
                 "compared with the first exactly as the models are: "
                 f"NRMSE {_num(floor['nrmse'])}, SSIM {_num(floor['ssim'], '.4f')}, per-pixel noise "
                 f"{_pct(floor['pixel_noise'])} (RMS relative noise of one render over the spray), penetration "
                 f"{_pct(floor['penetration_dev'], 2)} (means over {floor['n']} snapshot(s); `seed_to_seed_*` in "
                 f"`{ref}`'s rows of `results.csv`).\n")
    elif ref in summary:
        why = ("its second render failed" if "seed_to_seed_n" in summary[ref] else
               "`--no-reference-noise` / `reference_noise=False`")
        L.append(f"**Reference seed-to-seed:** not measured in this run ({why}): the NRMSE and SSIM above hold "
                 f"`{ref}`'s own sampling noise, of a size this report does not state.\n")
    absolute = [f"`{m}`" for m in _models.names(kind=_models.ABSOLUTE) if m in summary]
    L.append("Columns: deviation = (penetration - render's) / render's; NRMSE = ||a - b|| / ||b|| of "
             "max-normalised images; SSIM from scikit-image (7x7 window); NRMSE abs compares absolute "
             f"radiance (only the absolute models: {', '.join(absolute) or 'none run'}); core / edge / tip = "
             "the model's light in that region of the render's spray / the render's, after scaling the model "
             "to hold the render's light inside the rendered spray (1 = right; see `region_ratios`). "
             "NRMSE and SSIM hold the reference's own noise as well as the model's error: a model whose "
             "NRMSE (SSIM) is near the reference's seed-to-seed NRMSE (SSIM) is indistinguishable from the "
             "reference at that noise (a second render of the reference scores exactly the floor; an exact, "
             "noise-free model about 1/sqrt(2) of its NRMSE).\n")
    for table, trows in sections:
        L.extend(table.section(trows, files, meta.get("notes", {})))
    L.append("## Figures\n")
    for key, title in (("headline", "Headline: render with every model's boundary; penetration vs time"),
                       ("penetration", "Penetration vs time (Fig. 5a analogue) and deviation from the render "
                                       "(Fig. 5b)"),
                       ("images", "Images side by side (Fig. 4 analogue)"),
                       ("pareto", "Speed against error (Pareto)")):
        if key in files:
            L.append(f"### {title}\n\n![{key}]({Path(files[key]).name})\n")
    L.append("## Per-snapshot numbers\n")
    L.append("`results.csv` (one row per snapshot and model) and `regions.csv`.\n")
    L.append("| t (ms) | model | penetration (mm) | cone angle (deg) | s | dev. | NRMSE | SSIM | flag |")
    L.append("|---:|---|---:|---:|---:|---:|---:|---:|---|")
    order = {m: i for i, m in enumerate(_models.names())}
    for r in sorted(rows, key=lambda r: (r["time_s"], order[r["model"]])):
        L.append(f"| {r['time_s'] * 1e3:.3f} | `{r['model']}` | {_num(r['penetration_m'] * 1e3, '.2f')} | "
                 f"{_num(r['cone_angle_deg'], '.1f')} | {_num(r['seconds'])} | "
                 f"{_pct(r.get('penetration_dev', np.nan))} | "
                 f"{_num(r.get('nrmse', np.nan))} | {_num(r.get('ssim', np.nan))} | {r.get('flag', '')} |")
    L.append("")
    atomic_write_text(Path(path), "\n".join(L) + "\n")
    return Path(path)
