"""What the models of one snapshot share: the pipeline's options and the optics and grid built
once (a typed context, in place of a dict of string keys)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from mitsuspray import medium as _medium
from mitsuspray import optics as _optics

__all__ = ["SnapshotContext"]


@dataclass(eq=False)
class SnapshotContext:
    """One snapshot's state, passed to every model's ``run`` by :func:`mitsuspray.pipeline.run_snapshot`.

    Attributes
    ----------
    eq12_params : mitsuspray.models.eq12.Eq12Params or None
        The paper's free parameters (None: the defaults).
    quick_spp, full_spp : int or None
        Samples per pixel of the quick and the converged renders (None: the scene's); ``full_spp``
        also replaces the DBI render's ``[backlight] spp``.
    seed : int or None
        Render seed (None: the scene's).
    mass_fraction : float
        Liquid-mass fraction of the raw-CFD penetration (0.99, the paper's).
    optics, grid : the optics table and voxel grid, built by :meth:`optics_and_grid` once.
    prep_seconds : float
        Time it took to build them, added to the ``seconds`` of every model that used them. [s]
    used_prep : bool
        Whether the model now running used them (set by :meth:`optics_and_grid`).
    shared : dict
        State the models of one module share within the snapshot (e.g. one DBI render behind
        two result rows), keyed by the module's choice.
    """

    eq12_params: Any = None
    quick_spp: int | None = None
    full_spp: int | None = None
    seed: int | None = None
    mass_fraction: float = 0.99
    optics: Any = None
    grid: Any = None
    prep_seconds: float = 0.0
    used_prep: bool = False
    shared: dict = field(default_factory=dict)

    def optics_and_grid(self, cloud, geometry):
        """The optics table and voxel grid that ``incoherent`` and the renders share, built on
        first use. Returns ``(optics, grid)``."""
        if self.grid is None:
            t0 = time.perf_counter()
            self.optics = _optics.build_optics(geometry.scene, cloud)
            self.grid = _medium.voxelize(cloud, self.optics, geometry)
            self.prep_seconds = time.perf_counter() - t0
        self.used_prep = True
        return self.optics, self.grid
