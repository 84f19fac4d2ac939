"""Render outputs: EXR + PNG preview + JSON sidecar."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mitsuspray._files import atomic_paths, strict_json_text
from mitsuspray.io import images as _images
from mitsuspray.io.images import TONE_MAP, write_exr, write_png_preview
from mitsuspray.engine.driver import RenderResult
from mitsuspray.engine.inputs import RenderError

__all__ = ["save_render", "read_exr"]


def save_render(result: RenderResult, out_exr: str | os.PathLike) -> dict:
    """Write ``OUT.exr`` (float32 radiance, :func:`mitsuspray.io.images.write_exr`), ``OUT.png`` (tone-mapped
    preview) and ``OUT.json`` (sidecar: metadata, tone map, units), each atomically
    (temporary file in the same folder, then rename). Returns {"exr","png","json"} paths."""
    out = Path(out_exr)
    if out.suffix.lower() != ".exr":
        raise RenderError(f"--out {out}: the output must end in .exr")
    png_path = out.with_suffix(".png")
    json_path = out.with_suffix(".json")
    # All three are renamed into place only once all three are written; all or none.
    with atomic_paths(out, png_path, json_path) as (tmp_exr, tmp_png, tmp_json):
        write_exr(tmp_exr, result.image, atomic=False)
        white = write_png_preview(tmp_png, result.image, atomic=False)
        side = dict(result.metadata)
        side.update({"exr": out.name, "png": png_path.name, "seconds_total": result.seconds,
                     "spp": result.spp, "seed": result.seed,
                     "png_tone_map": TONE_MAP, "png_white_radiance": white,
                     "image_stats": {"mean": float(result.image.mean()),
                                     "max": float(result.image.max()),
                                     "p99_5": white}})
        tmp_json.write_text(strict_json_text(side, indent=2))  # NaN -> null (standard JSON)
    return {"exr": str(out), "png": str(png_path), "json": str(json_path)}


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read a single-channel float EXR written by :func:`save_render` -> float64 (rows, cols)
    (:func:`mitsuspray.io.images.read_exr`; kept here for existing callers)."""
    return _images.read_exr(path)
