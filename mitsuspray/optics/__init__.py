"""Droplet optics for rendering: size classes, cross sections and Mie phase tables.

All Mie numbers come from :mod:`mitsuspray.optics.mie` ([1]_); refractive indices from
:mod:`mitsuspray.optics.materials` (through :class:`mitsuspray.scene.SceneSpec`). Pure NumPy.

Size classes
------------
``K`` classes over the snapshot's diameter range ``[d_min, d_max]``: log-spaced edges, or with
``class_edges = "light"`` edges at equal shares of the snapshot's ``n C_sca`` (each class then
carries 1/K of the scattered light). What a class holds depends on whether droplet counts are
known:

* with counts (a ParcelCloud, or ``counts=``) -- the snapshot's OWN diameters: each class
  holds the distinct diameters that fall in it with their droplet numbers ``n_i`` (duplicates
  merged), and its cross sections and phase function are the exact mixture of those droplets,
  evaluated at those diameters (exact Mie)::

      c_ext = sum n_i C_ext(d_i) / sum n_i   (same for c_sca),
      p_k(mu) = sum n_i C_sca(d_i) p(d_i, mu) / sum n_i C_sca(d_i).

  This is exact for a class with at most ``J`` (``sub_diameters``, default 512) distinct
  diameters. A class with more gets ``J`` groups of consecutive diameters holding equal shares
  of its ``n C_sca``; each group is represented by its light-weighted median diameter (a
  diameter of the snapshot) carrying the group's ``n C_sca``, so the table stays bounded at
  ``K x J`` nodes while its total scattering stays exact (the cross sections are exact averages
  over all the class's diameters either way). Measured in validation/results/optics_classes.md.
* without counts (a list of diameters only): ``J`` sub-diameters at the midpoints (in log d) of
  ``J`` equal sub-intervals of each bin, uniform weights (a size range, not a snapshot); each
  sub-interval's cross sections are averaged (64 points of the fine table) over it. The error
  of the 90 deg class mean against the number of sub-diameters is in
  ``validation/results/docstring_measurements.md``.

Why the mixture and not the centre: the 90 deg intensity of one droplet swings by factors of
several with size (the paper's Fig. 1) and changes within a milliradian of angle. The
representative ``diameter_m`` is the bin's geometric centre. The render's single scattering
does not go through the classes at all (:func:`droplet_scattering`, per droplet); the classes
serve the higher orders.

Phase tables
------------
On a uniform grid of ``M`` cosines ``mu_i = -1 + 2 i / (M - 1)`` (first value backscatter,
last forward, the order Mitsuba's ``tabphase`` expects). Node values are *cell averages*:
``p_i = (1 / 2 pi |c_i|) * integral over c_i of p dOmega`` with ``c_i = [mu_i - h/2, mu_i +
h/2]`` clipped to [-1, 1] (``h = 2/(M-1)``), computed from the cumulative distribution of an
oversampled Mie evaluation in two passes: (1) every sub-diameter on a uniform theta grid,
0.1 deg for a snapshot's own diameters (a mixture of a few hundred of them still ripples in
angle, which 0.5 deg does not resolve; ``validation/results/docstring_measurements.md``),
0.5 deg for >= 256 evenly log-spaced sub-diameters without counts (smooth); (2) over the diffraction peak,
``theta < 1.5 theta_e`` with ``theta_e = min(30 / x_min, pi/4)``, 32 groups of sub-diameters on a
fine grid (8 angles per 1/x_max, ~30 across the lobe of width ~3.8/x), blended linearly into
pass 1 over ``[theta_e, 1.5 theta_e]``. Piecewise-linear interpolation of the nodes (tabphase)
integrates to exactly 1 (the oversampled quadrature's own error, ``norm_error``, is <= 2e-3),
and the energy of a forward peak narrower than one cell stays in the last cell instead of
being lost or aliased. With ``M = 100001`` (``h = 2e-5``) the diffraction lobe (first zero
at ``theta = 3.83 / x = 1.22 lambda / d``, ``1 - cos = 0.74 (lambda/d)^2``) spans >= 2 cells
for ``d <= 100 um``; larger droplets' lobes fall within ``theta < 6.3 mrad``. That keeps the
peak's integral but not its shape, which a DBI render records when its acceptance edges lie
inside the lobe (60 um droplets seen through 0.5 deg source and 0.25 deg lens cones:
``validation/results/dbi_forward_peak.md``). ``M = "auto"`` (the default,
:func:`~mitsuspray.optics.build.auto_n_mu`) therefore starts from M = 100001, raised to 16 cells
across the lobe of the largest droplet when the DBI acceptance's inner edge or the truncation
angle lies within two lobes (and to 4 cells inside the truncation angle); a DBI render warns
when its table has fewer (:func:`~mitsuspray.optics.build.required_n_mu`). Most of the cost
of building the tables is pass 1 of the largest bins.

Forward-peak truncation (optional, ``truncation_deg > 0``)
----------------------------------------------------------
delta-M style [2]_ with a flat top: ``p_tr(mu) = p(mu)`` for ``mu <= mu_t = cos(theta_t)`` and
``p(mu_t)`` above; the removed fraction ``f = 1 - integral p_tr dOmega`` is treated as
unscattered: ``p* = p_tr / (1 - f)``, ``C_sca* = (1 - f) C_sca``, ``C_ext* = C_ext - f C_sca``.
This conserves the absorption cross section and the scattered intensity ``C_sca p`` at every
angle outside the cone exactly. Its cost in g and in images is measured in
``validation/study_truncation.py``.

Per-parcel cross sections and differential cross sections
----------------------------------------------------------
:func:`droplet_scattering` gives each droplet's own ``C_ext``, ``C_sca`` and ``dC_sca/dOmega``
at given scattering angles (unpolarised ``(|S1|^2 + |S2|^2) / (2 k^2)``, or eq. (2) of the paper
for a polarised sheet) from exact Mie at every distinct diameter, up to
:data:`MAX_EXACT_DIAMETERS` distinct diameters per call. :func:`parcel_cross_sections` (and
``OpticsTable.parcel_cross_sections``) use it, so the voxel grid's extinction is exact per
droplet: a fine table in log d misses single droplets on resonance ripples by several per
cent, which at a sheet optical depth of 10 moves a voxel's transmittance by as much. Beyond
the limit the fine log-spaced table (``Delta x <= 1`` at the largest size, >= 2000 points,
linear in log d) takes over: the ripples it misses average out over a population. Sizes of
these errors on the bundled sample: ``validation/results/docstring_measurements.md``.

On-disk cache
-------------
The fine cross-section table (namespace ``mie-xs``) and the bin phase tables
(``optics-phase``) go through :func:`mitsuspray.optics.cache.cached_arrays`, keyed on everything
they depend on (m, wavelength, n_medium, the sub-diameters and their C_sca-weighted number
weights, n_mu) and on a hash of this module, :mod:`mitsuspray.optics.mie` and the native core, so a
second snapshot, CLI run or Dask worker with the same inputs reads the tables instead of
recomputing them. Location and
bypass: ``$MITSUSPRAY_CACHE`` / ``MITSUSPRAY_NO_CACHE=1`` (see :mod:`mitsuspray.optics.cache`).

References
----------
.. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
       Particles*, Wiley, New York, 1983.
.. [2] W. J. Wiscombe, "The delta-M method: rapid yet accurate radiative flux calculations
       for strongly asymmetric phase functions", *Journal of the Atmospheric Sciences*
       34(9), 1408-1422, 1977.
"""

from mitsuspray.optics.build import build_optics
from mitsuspray.optics.cross_sections import CrossSectionTable, clear_cross_section_cache, cross_section_table
from mitsuspray.optics.droplet import DropletNodes, droplet_scattering, droplet_scattering_nodes, parcel_cross_sections
from mitsuspray.optics.inputs import OpticsError, optics_inputs
from mitsuspray.optics.per_droplet import MAX_EXACT_DIAMETERS
from mitsuspray.optics.phase import truncate
from mitsuspray.optics.table import OpticsTable, bin_index

__all__ = ["OpticsTable", "CrossSectionTable", "build_optics", "truncate", "bin_index",
           "parcel_cross_sections", "droplet_scattering", "droplet_scattering_nodes", "DropletNodes",
           "MAX_EXACT_DIAMETERS", "cross_section_table",
           "optics_inputs", "OpticsError", "clear_cross_section_cache"]
