"""Which threshold rule reads the penetration, and does the model verdict depend on it?

Runs ``mitsuspray validate`` on the bundled sample with the settings of the validation report
(``--spp 256 --quick-spp 16``, default models and scene: the reference ``render`` is multiple
scattering with the full Mie phase function) once per threshold rule:

* ``fraction_of_max`` 0.05 (the default: our reading of SAE J2715's "95 %");
* ``cumulative`` 0.95 (the brightest pixels holding 95 % of the light);
* ``otsu`` (Otsu's between-class variance threshold);
* ``fraction_of_max`` 0.95 (the literal reading: pixels above 0.95 x the maximum).

Each rule is run twice, with the scene's seed and with ``--seed 1``; the second run tells how
much of a model's deviation from the reference is the reference's Monte Carlo noise. The
cumulative and Otsu reports (seed 0) are kept in ``validation/results/threshold_<rule>/``; the
summary of all six runs goes to ``validation/results/threshold_rules.md`` and ``.json``.
The eq. 12 sensitivity study is skipped (``--no-sensitivity``): it does not depend on the rule.

Run:  PYTHONPATH=. python validation/study_threshold_rules.py
      (run times in the md; ``--markdown-only`` rewrites the md from the json)
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"
CASE = "mitsuspray/data/sample/paper_isooctane_10MPa"
RULES = {"fraction_of_max": [], "cumulative": ["--threshold", "cumulative", "--fraction", "0.95"],
         "otsu": ["--threshold", "otsu"],
         "fraction_of_max 0.95": ["--threshold", "fraction_of_max", "--fraction", "0.95"]}
SEEDS = (0, 1)
LITERAL = "fraction_of_max 0.95"  # finds a few core pixels, not the spray's tip
KEEP = ("cumulative", "otsu")  # reports kept in the repository (seed 0)


def _run(rule: str, seed: int, out: Path) -> float:
    shown = out.relative_to(ROOT) if out.is_relative_to(ROOT) else out  # report.md records it
    cmd = [sys.executable, "-m", "mitsuspray.cli", "validate", CASE, "--out", str(shown),
           "--spp", "256", "--quick-spp", "16", "--no-sensitivity", *RULES[rule]]
    if seed:
        cmd += ["--seed", str(seed)]
    t = time.perf_counter()
    print("mitsuspray " + " ".join(cmd[3:]), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    secs = time.perf_counter() - t
    if out.is_relative_to(ROOT):  # kept in the repository: no per-snapshot EXRs, no local paths
        for sub in ("snapshots", "snapshots_dbi"):
            shutil.rmtree(out / sub, ignore_errors=True)
        rep = out / "report.md"
        rep.write_text(rep.read_text().replace(f"{ROOT}/", ""))
    return secs


def _read(out: Path) -> dict:
    """{model: {"dev": [per-snapshot penetration deviation], "pen_mm": [...]}} from results.csv."""
    res: dict = {}
    with open(out / "results.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if row["model"] in ("dbi", "raw_plv"):  # back-lit liquid length: not a Mie reading
                continue
            r = res.setdefault(row["model"], {"time_s": [], "dev": [], "pen_mm": []})
            r["time_s"].append(float(row["time_s"]))
            r["dev"].append(float(row["penetration_dev"]))
            r["pen_mm"].append(1e3 * float(row["penetration_m"]))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--markdown-only", action="store_true")
    ap.add_argument("--rules", default=None,
                    help="comma-separated rules to (re)run; the others are read from threshold_rules.json")
    args = ap.parse_args(argv)
    path = RESULTS / "threshold_rules.json"
    if args.markdown_only:
        _write_md(json.loads(path.read_text()))
        return 0
    todo = list(RULES) if args.rules is None else args.rules.split(",")
    unknown = [r for r in todo if r not in RULES]
    if unknown:
        ap.error(f"--rules: unknown rule(s) {unknown}; choose from {list(RULES)}")
    runs = [] if args.rules is None else \
        [r for r in json.loads(path.read_text())["runs"] if r["rule"] not in todo]
    with tempfile.TemporaryDirectory() as tmp:
        for rule in todo:
            for seed in SEEDS:
                out = (RESULTS / f"threshold_{rule}") if (rule in KEEP and seed == 0) else \
                    Path(tmp) / f"{rule.replace(' ', '_')}_{seed}"
                secs = _run(rule, seed, out)
                runs.append({"rule": rule, "seed": seed, "seconds": secs,
                             "kept_in": str(out.relative_to(ROOT)) if out.is_relative_to(ROOT) else None,
                             "models": _read(out)})
    runs.sort(key=lambda r: (list(RULES).index(r["rule"]), r["seed"]))
    out = {"case": CASE, "spp": 256, "quick_spp": 16, "seeds": list(SEEDS), "runs": runs}
    (RESULTS / "threshold_rules.json").write_text(json.dumps(out, indent=2))
    _write_md(out)
    return 0


def _write_md(out: dict) -> None:
    runs = {(r["rule"], r["seed"]): r for r in out["runs"]}
    models = [m for m in runs[("fraction_of_max", 0)]["models"] if m != "render"]
    s0, s1 = out["seeds"]
    lines = ["# Threshold rules against the multiple-scattering reference "
             "(validation/study_threshold_rules.py)", "",
             f"`mitsuspray validate {out['case']} --spp {out['spp']} --quick-spp {out['quick_spp']} "
             "--no-sensitivity` with each threshold rule, seeds "
             f"{s0} and {s1}; reference `render` = every scattering order, full Mie phase, thin lens "
             "f/2.8. Mean signed penetration deviation from the reference over the three snapshots "
             "(0.25, 0.5, 1 ms); in brackets the other seed's value. The reference's penetration "
             "itself, and how far it moves between the seeds, in the first rows.", "",
             "| | " + " | ".join(f"`{r}`" for r in RULES) + " |",
             "|---|" + "---:|" * len(RULES)]

    def pen(rule, seed):
        return runs[(rule, seed)]["models"]["render"]["pen_mm"]

    row = ["`render` penetration (mm) at 0.25 / 0.5 / 1 ms"]
    for rule in RULES:
        row.append(" / ".join(f"{v:.2f}" for v in pen(rule, s0)))
    lines.append("| " + " | ".join(row) + " |")
    row = [f"`render` seed {s1} - seed {s0} (worst of 3, %)"]
    for rule in RULES:
        a, b = np.array(pen(rule, s0)), np.array(pen(rule, s1))
        row.append(f"{100 * np.max(np.abs(b / a - 1)):.2f}")
    lines.append("| " + " | ".join(row) + " |")
    for m in models:
        row = [f"`{m}`"]
        for rule in RULES:
            a = np.mean(runs[(rule, s0)]["models"][m]["dev"])
            b = np.mean(runs[(rule, s1)]["models"][m]["dev"])
            row.append(f"{100 * a:+.1f} % ({100 * b:+.1f})")
        lines.append("| " + " | ".join(row) + " |")
    tip_rules = [r for r in RULES if r != LITERAL]
    lit = " / ".join(f"{v:.1f}" for v in pen(LITERAL, s0))
    lit1 = " / ".join(f"{v:.1f}" for v in pen(LITERAL, s1))
    lines += ["", f"The literal reading `{LITERAL}` (pixels above 0.95 x the maximum) puts the "
              f"reference's tip at {lit} mm (seed {s1}: {lit1} mm): the largest region above it is a "
              "small bright patch (within a few mm of the nozzle at the early times), not the "
              "spray, so its column says nothing about the models "
              "and is left out below.", ""]
    lines += ["Ranking by mean |deviation| (seed " + f"{s0}; seed {s1} in brackets):", ""]
    for rule in tip_rules:
        rank = []
        for seed in (s0, s1):
            ms = runs[(rule, seed)]["models"]
            rank.append(sorted((m for m in models if m in ms and m != "render_quick"),
                               key=lambda m: np.mean(np.abs(ms[m]["dev"]))))
        lines.append(f"* `{rule}`: " + ", ".join(
            f"`{m}` {100 * np.mean(np.abs(runs[(rule, s0)]['models'][m]['dev'])):.1f} %"
            for m in rank[0]) + " (" + ", ".join(rank[1]) + ")")
    lines += ["", "The paper's claim (eq. 12 closer to the image's tip than the raw 99 %-mass "
              "penetration), mean |deviation| of `eq12` vs `raw_mass99`:", ""]
    for rule in tip_rules:
        ms = runs[(rule, s0)]["models"]
        a, b = (np.mean(np.abs(ms[m]["dev"])) for m in ("eq12", "raw_mass99"))
        lines.append(f"* `{rule}`: {100 * a:.1f} % vs {100 * b:.1f} %: "
                     + ("supports it" if a < b else "does not support it"))
    lines += ["", "Before (the same study against the earlier single-scattering reference, 128 spp, "
              "reports of 5970fc8): `cumulative` ranked `incoherent` 0.1 %, `raw` 3.6 %, "
              "`eq12_n` 4.7 %, `eq12` 5.3 %, `raw_mass99` 7.1 %; `otsu` ranked `incoherent` 0.2 %, "
              "`raw` 4.1 %, `raw_mass99` 5.2 %, `eq12_n` 5.5 %, `eq12` 6.3 %. Single-scattering "
              "models now sit 3-5 % long under the three tip-finding rules, because the reference's multiply "
              "scattered light brightens the core more than the tip.", ""]
    lines += ["Run times: " + ", ".join(f"{r['rule']} seed {r['seed']} {r['seconds']:.0f} s"
                                             for r in out["runs"]) + " (2 shared cores).",
              "Full reports (seed 0): " + ", ".join(f"`{r['kept_in']}`" for r in out["runs"]
                                                     if r["kept_in"]) +
              "; the `fraction_of_max` one is the validation report (`validation/report/`).", ""]
    (RESULTS / "threshold_rules.md").write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
