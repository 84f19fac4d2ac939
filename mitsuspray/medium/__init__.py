"""Parcels -> voxel grids of extinction, albedo and size-class scattering (pure NumPy).

Grid
----
Axis-aligned with the scene frame of :class:`mitsuspray.scene.SceneGeometry`: grid x along
``e_sheet`` (the sheet's propagation), y along ``e_axis`` (the spray axis), z along
``e_normal`` (toward the camera). Arrays are ``(nz, ny, nx)`` (x fastest, Mitsuba's
``gridvolume`` layout). Voxels are cubes of edge ``h = voxel_size_m``; voxel ``(k, j, i)``
covers scene coordinates ``lower + h * [(i, j, k), (i+1, j+1, k+1))``, its centre at
``+ 0.5 h``. The grid covers the *whole* cloud plus one voxel on each side (never cropped to
the sheet: droplets between the sheet and the camera shelter). ``to_world`` maps the unit cube
``[0, 1]^3`` onto the grid in world coordinates (Mitsuba's convention for ``gridvolume`` and
for a ``cube`` bounding the medium after ``scale(0.5) translate(1)``), det > 0.

Deposition kernel (per unit volume)
-----------------------------------
A parcel of ``n`` droplets of extinction cross section ``C_ext`` contributes
``n C_ext W(x - x_p)`` to ``sigma_t`` (1/m), where ``W`` integrates to 1:

* ``"cic"``: ``W`` is a uniform cube of edge ``w = max(l, h)`` centred on the
  parcel, deposited exactly: each voxel gets the cube's volume fraction inside it (per axis
  the overlap of ``[u - w/2, u + w/2]`` with the voxel, so ``sum(sigma_t) * h^3 ==
  sum(n C_ext)`` to float32 round-off). ``l`` is a physical smoothing length
  (``grid.smoothing_length_mm``, :func:`smoothing_lengths`), independent of the voxel size;
  for ``w = h`` (``l <= h`` or ``"voxel"``) this is the classic cloud-in-cell deposit, the
  trilinear weights ``prod (1 - |u - u_c|)`` to the 8 voxels whose centres surround the
  parcel.
* ``"auto"`` (default): ``"gaussian"`` where the box's median width spans more than two
  pixels (its faces would show as squares), else ``"cic"`` (the gaussian's support spans
  5^3 voxels per parcel at the automatic voxel, the box's 3^3:
  :func:`mitsuspray.medium.deposit.auto_kernel`).
* ``"gaussian"``: an isotropic Gaussian of the same variance as that cube (sigma =
  w / sqrt(12) per axis), truncated at 3 sigma, integrated exactly over the voxels
  (:func:`mitsuspray.medium.weights.gaussian_weights`): a parcel is imaged round, where the
  cube's faces show as squares once pixels are finer than w; on the same voxels the two
  agree in total and per 5-mm bin within the render's noise
  (validation/results/kernel_smooth.md).
* ``"ngp"`` (nearest grid point): all of it to the voxel containing the parcel.

Why a physical width: a CFD parcel is a point standing for droplets spread over its
neighbourhood. Spread over one voxel, its own optical depth across the kernel is
``tau_self = n C_ext / h^2``, so with finer voxels every parcel shadows itself more and the
image dims without converging (the bundled 1 ms sample's single-scattered total fell by 42 %
from 0.6-mm to 0.15-mm voxels, the light-weighted tau_self rose from 0.2 to 3.6). With ``l``
fixed, finer voxels only resolve the same field (validation/results/voxel_convergence.md).
The default ``"auto"`` is one length for the cloud: the edge of the cube that holds one
parcel at the parcel density implied by the median nearest-neighbour spacing ``s_nn`` of
uniform random points, ``l = 1.82 s_nn``. ``"local"`` gives each parcel the cube edge at the
parcel density of its 8 nearest neighbours (the k-nearest-neighbour density estimate; dense
cores get narrow kernels, the sparse tip wide ones, capped at 4 times the median). Both
converge as the voxels get finer, to limits 2-3 % apart on the sample (the physical
uncertainty of where a parcel's droplets are); ``"auto"`` was chosen because at the default
voxel size it is within ~1 % of its fine-voxel limit (``"local"``: up to 5 %, its dense-core
kernels are narrower than the voxels) and it needs no k-NN query of every parcel. The grid
gets ``ceil(w_max / 2h) + 1`` voxels of padding so every box lies inside it.

``sigma_s_by_class[k]`` is deposited the same way with ``n C_sca`` of the parcels in size
class ``k`` (:func:`mitsuspray.optics.bin_index`), so at any point the exact mixture phase
function is ``sum_k sigma_s_k p_k / sigma_s``: a renderer picks class ``k`` with probability
``sigma_s_k / sigma_s`` and samples ``p_k``. ``albedo = sigma_s / sigma_t``; empty voxels get
the cloud's mean albedo so that interpolation at the medium's edge does not darken it.
Cross sections are exact per parcel (:meth:`OpticsTable.parcel_cross_sections`: exact Mie at
each distinct diameter, with the table's forward-peak truncation if it has one).

Single-scattering coefficient (optional, ``beta_mu``): ``beta(mu_p) = sum n dC_sca/dOmega(mu_p)
/ V`` (1/(m sr)) of every parcel's OWN diameter at a few scattering-angle cosines ``mu_p``
(:func:`mitsuspray.optics.droplet_scattering`, untruncated, the sheet's polarisation),
deposited with the same kernel as sigma_t and stored only for the grid layers along z that
overlap the sheet slab (``beta_slab_m``): (P, nk, ny, nx) float32. The render's order-1 term
reads it instead of ``sum_k sigma_s_k p_k``, which is exact only when every voxel holds its
size classes' average droplet.

Resolution
----------
From the scene's ``[grid]`` (``voxel_size_mm``, or ``resolution = [nx, ny, nz]`` as the most
voxels per axis) or automatic: ``h = clip(s_nn, pixel, 4 pixel)`` with ``s_nn`` the median
nearest-neighbour parcel spacing (the ``"auto"`` box, 1.82 s_nn, then spans ~1.8 voxels: on
the sample the single-scattered total is within ~2 % of its fine-voxel limit; coarser than 4
pixels blurs the image); with the ``"gaussian"`` kernel at most ``max(2 pixel, sigma)`` (the
kernel's sigma from the median width), so once pixels are finer than the parcel spacing the
voxels resolve the smooth kernel instead of showing as squares; then coarsened until the grid
respects ``max_voxels`` and ``memory_limit`` (a box narrower than the coarsened voxel is one
voxel wide). An explicit size above the limits raises :class:`GridTooLargeError` before anything is allocated.

Optical depth helpers
---------------------
:func:`optical_depth_to_sheet_entry` (along ``-e_sheet`` back to where the sheet enters the
grid) and :func:`optical_depth_to_camera` (along ``camera_dir`` out of the grid) are cumulative
sums along grid axes for the default 90 deg telecentric camera, exact for the voxel field
taken as piecewise constant along the ray (bilinear across it with ``interpolation="linear"``,
nearest column with ``"nearest"``); other cameras fall back to ray marching
(:func:`optical_depth_along`). Float64 throughout, so optical depths >> 10 stay accurate.
"""

from __future__ import annotations

from mitsuspray.medium import weights as weights  # (the deposit slice size is read there)
from mitsuspray.medium.deposit import voxelize
from mitsuspray.medium.depth import lookup, optical_depth_along, optical_depth_to_camera, optical_depth_to_sheet_entry
from mitsuspray.medium.grid import GridTooLargeError, VoxelGrid, grid_bytes_per_voxel
from mitsuspray.medium.single import single_scattering_grid
from mitsuspray.medium.size import POISSON_MEDIAN_TO_CELL as POISSON_MEDIAN_TO_CELL
from mitsuspray.medium.size import SMOOTHING_CAP as SMOOTHING_CAP
from mitsuspray.medium.size import SMOOTHING_NEIGHBOURS as SMOOTHING_NEIGHBOURS
from mitsuspray.medium.size import choose_voxel_size
from mitsuspray.medium.size import smoothing_lengths as smoothing_lengths
from mitsuspray.medium.weights import DEPOSIT_SLICE as DEPOSIT_SLICE

# The physics API; smoothing_lengths and the constants are importable here too, the weight and
# index helpers from their submodules (each with its __all__).
__all__ = ["VoxelGrid", "GridTooLargeError", "voxelize", "single_scattering_grid", "choose_voxel_size",
           "optical_depth_to_sheet_entry", "optical_depth_to_camera", "optical_depth_along",
           "lookup", "grid_bytes_per_voxel"]
