"""The validation study: every model on every snapshot of a case, against the converged render.

:func:`validate` runs :func:`mitsuspray.pipeline.run_snapshot` over all snapshots of a case and
writes, in ``out_dir``:

``results.csv``            one row per snapshot and model (time_s, model, penetration_m,
                           cone_angle_deg, seconds, area_m2, nrmse, ssim, nrmse_abs,
                           penetration_dev, boundary_found, flag, ...), SI units; the
                           reference's rows add its seed-to-seed floor (``seed_to_seed_*``:
                           :data:`~mitsuspray.report.validation.SEED_TO_SEED_KEYS`), from a second
                           render of it with another seed (``reference_noise=False`` skips it);
``regions.csv``            per snapshot and model: where the image differs from the render
                           (dense core, edge, tip; see :func:`region_ratios`);
``penetration.png``        penetration versus time for all models (the paper's Fig. 5a) and the
                           deviation of each from the converged render (Fig. 5b);
``images.png``             the images side by side at one time with their boundaries (Fig. 4);
``pareto.png``             time per snapshot versus penetration error, image NRMSE and SSIM;
``headline.png``           the render with every model's boundary, and penetration vs time;
``report.md``              the numbers as tables and the findings in words;
``snapshots/``             per-snapshot images (``.npy``) and rows (``rows.json``);

and each model's own tables, sections and figures (its ``tables``:
:class:`mitsuspray.models.ReportTable`, e.g. ``dbi.csv`` and ``eq12_sensitivity.csv``).

Every file is written to a temporary name and renamed when complete.

Modules: :mod:`~mitsuspray.report.diagnostics` (region ratios, size shares),
:mod:`~mitsuspray.report.figures`, :mod:`~mitsuspray.report.markdown` (CSV, summary, findings,
``report.md``) and :mod:`~mitsuspray.report.validation` (:func:`validate`).
"""

from __future__ import annotations

from mitsuspray.report.diagnostics import region_ratios, size_shares
from mitsuspray.report.figures import figure_headline, figure_images, figure_pareto, figure_penetration
from mitsuspray.report.markdown import findings, summarise, write_csv, write_markdown
from mitsuspray.report.validation import (SnapshotStudy, ValidationError, ValidationReport,
    output_files, validate)

__all__ = ["ValidationError", "ValidationReport", "validate", "region_ratios", "size_shares",
           "write_csv", "SnapshotStudy", "output_files", "figure_headline",
           "figure_images", "figure_pareto", "figure_penetration", "findings", "summarise",
           "write_markdown"]
