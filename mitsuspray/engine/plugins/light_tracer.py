"""Light tracing of the sheet's multiply scattered light to the camera (Dr.Jit, vectorised).

Photons leave the grid face where the sheet enters. A face cell is drawn with probability
proportional to the sheet's power through it times the chance 1 - T that its row along the
sheet scatters at all, the point inside it like the sheet's profile; the first flight is
forced to collide, so every photon carries the same weight. Photons then fly by exact free
flight through the voxel traversal and scatter with the size-resolved tabulated phase
function (the sampler of :mod:`mitsuspray.engine.plugins.random_walk`; the albedo weights the
photon). Each collision x (photon arriving along d with weight w) is seen by the camera in
up to three ways, with a camera ray direction d2 drawn like the sheet integrator's thin lens
(uniform over the tan-disk about the chief ray; the chief ray itself for a pinhole); a later
vertex y is seen along the ray through y and the same lens point (perspective; for a
telecentric camera along d2 itself), and "-d2" below means that ray's reverse at each vertex:

(a) directly, for orders >= 2 whose scattering toward the camera is a *side* scattering
    (mu = d . (-d2) < ``cos_cut``): ``w p(x, mu) T_cam(x)`` splatted where the ray meets the
    sheet mid-plane;
(b) through one more scattering y inside the camera's forward cone: a direction w1 is drawn
    from the size classes' phase functions about -d2 (half uniform over the classes, half by
    their total sigma_s), y by free flight along it, and
    ``w p(x, d . w1) / q(w1) albedo(y) p(y, w1 . (-d2)) T_cam(y)`` is splatted for
    w1 . (-d2) >= ``cos_cut`` (y scatters forward) and d . w1 < ``cos_cut`` (x scatters to
    the side). The proposal follows y's diffraction peak, so p(y) / q stays below ~2K.
(c) (``forward_chain = 3``) through two forward scatterings y, y2: from the same y, a
    direction w2 from a one-sample MIS mixture (share ``MIX_CAMERA`` each) of the camera lobe
    about -d2 and y's own phase function about w1, y2 by free flight, and
    ``w p(x, d . w1) / q(w1) albedo(y) p(y, w1 . w2) / m(w2) albedo(y2) p(y2, w2 . (-d2))
    T_cam(y2)`` is splatted for w1 . w2 >= ``cos_cut`` and w2 . (-d2) >= ``cos_cut`` (both
    forward; w1 itself may lie outside the camera's cone) and a side scattering at x.
(d) (``forward_chain = 4``) one step further in the same way: from y2 a direction w3 from
    the mixture about -d2 and y2's phase function about w2, y3 by free flight, splatted for
    three forward scatterings (y, y2 and y3 toward the camera) after x's side scattering.

The remaining paths, whose last ``forward_chain`` scatterings are all forward, are the sheet
integrator's (``forward_cone_cos``, ``forward_vertices``): its camera-side walk follows
forward chains from the camera, while light tracing follows the chains along the sheet (which
the walk reaches only through its source-lobe mixture). Each path is counted by exactly one of
(a), (b), (c), (d) and the walk, so the sum is unbiased for any ``cos_cut``; ``cos_cut=None``
counts every order >= 2 through (a) alone.

Splat weight: a pixel's value is the mean over its footprint and over the lens disk of the
radiance along the rays, so a vertex y seen along d2 adds
``value / (A_pix |d2 . e_normal|) x (dA_obj / dA_mid)`` to the pixel where the ray meets the
mid-plane (A_pix: pixel area in the object plane; dA_obj / dA_mid = |camera_dir . e_normal|
for a telecentric camera, ``D^2 |d . e_normal| / (|y - c|^2 cos^3)`` for a perspective one,
whose rays diverge from the pinhole c). For a perspective lens the chief ray is taken through
the vertex rather than through its mid-plane point (an angle of order sheet thickness x
lens angle / distance).

Units: the medium's length unit (mm in the render) for positions and 1/sigma; the sheet's
irradiance in W/m^2; photon weights carry irradiance x area (W/m^2 x length^2) and the pixel
area is in the same length^2, so images are W m^-2 sr^-1 like the sheet integrator's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mitsuspray._llvm import drjit as dr, import_mitsuba
from mitsuspray.engine.plugins._data import MediumData, SheetData, face_cells
from mitsuspray.engine.plugins._jit import opaque_float, opaque_point
from mitsuspray.engine.plugins.size_phase import phase_for

__all__ = ["CameraData", "light_trace"]

#: Share of the camera lobe in the one-sample MIS mixture of connections (c) and (d).
MIX_CAMERA = 0.5


@dataclass(eq=False)
class CameraData:
    """The camera of a render in the medium's frame and length unit.

    projection : "telecentric" or "perspective".
    shape : (rows, cols) pixels.
    pixel_size : pixel edge in the object plane (length unit of the medium).
    image_origin : (3,) object-plane point of the corner of pixel (0, 0).
    e_col, e_row : (3,) unit directions of +col and +row in the object plane.
    camera_dir : (3,) unit direction from the sheet toward the camera (object-plane normal).
    camera_position : (3,) pinhole (perspective; unused for telecentric).
    camera_distance : distance from the pinhole to the object plane along the axis.
    lens_tan : tan of the object-side acceptance half angle (0: pinhole / telecentric).
    """

    projection: str
    shape: tuple
    pixel_size: float
    image_origin: np.ndarray
    e_col: np.ndarray
    e_row: np.ndarray
    camera_dir: np.ndarray
    camera_position: np.ndarray
    camera_distance: float
    lens_tan: float = 0.0


def _jit_float(mi, a):
    """A Dr.Jit Float of ``a`` from a 64-byte-aligned float32 copy: Dr.Jit maps a NumPy
    array and writes its alignment into the kernel, so an unaligned one compiled another."""
    a = np.ascontiguousarray(a, np.float32).ravel()
    buf = np.empty(a.size + 16, np.float32)
    off = (-buf.ctypes.data % 64) // 4
    out = buf[off:off + a.size]
    out[...] = a
    return mi.Float(out)


def _emission(sheet: SheetData, medium: MediumData, n: int, rng: np.random.Generator):
    """Photon start points on the grid's entry face and their weights.

    The face is split into its voxel cells (j along e_axis, k along e_normal); a cell is drawn
    with probability proportional to the sheet's power through it times 1 - T_jk (T_jk the
    transmittance of its whole row along e_sheet), and the point inside it like the sheet's
    profile (uniform along the axis). The first flight is then forced to collide (weight
    1 - T_jk), so every photon carries the same weight: sum_jk P_jk (1 - T_jk) / n
    (W/m^2 x length^2). Returns (points (n, 3), per-photon weight before the forced flight's
    1 - T, (n,)), or empty arrays when no lit cell holds droplets."""
    fc = face_cells(sheet, medium)
    Wc = fc.power * -np.expm1(-fc.tau_row)
    total = float(Wc.sum())
    if not total > 0:
        return np.zeros((0, 3)), np.zeros(0)
    # sorted by cell: neighbouring photons (one SIMD packet) start together and read the same
    # voxels: ~14 % less time at 512^2 (validation/results/kernel_reuse.md); the order of iid
    # draws is immaterial
    cell = np.sort(rng.choice(Wc.size, size=n, p=(Wc / total).ravel()))
    j, k = np.divmod(cell, medium.shape[2])
    u = rng.random((n, 2))
    pts = fc.points(j, k, u[:, 0], u[:, 1])
    w = total / n / -np.expm1(-fc.tau_row[j, k])
    return pts, w


def light_trace(medium: MediumData, sheet: SheetData, camera: CameraData, *, n_photons: int,
                seed: int = 0, max_order: int = 256, rr_order: int = 1 << 30,
                rr_survival: float = 0.9, cos_cut: float | None = None,
                forward_chain: int = 2,
                batch: int = 1 << 19, variant: str = "llvm_ad_mono") -> np.ndarray:
    """Orders 2 .. ``max_order`` of the sheet's light as the camera sees it, by light tracing.

    Parameters
    ----------
    medium, sheet : the voxel medium and the sheet, in one frame and length unit.
    camera : the camera in the same frame and unit.
    n_photons : photons traced (in batches of ``batch``).
    seed : seed of the photons' random numbers.
    max_order : scatterings per path followed (>= 2).
    rr_order, rr_survival : Russian roulette from this order on, survival probability.
    cos_cut : count only connections whose scattering toward the camera has cosine below this
        (None: every angle; see the module docstring).
    forward_chain : 2 (connections (a), (b)), 3 (also (c)) or 4 (also (d)); the sheet integrator's
        ``forward_vertices`` must be the same, so that each path is counted once.
    variant : Mitsuba variant.

    Returns
    -------
    (rows, cols) float64 image, W m^-2 sr^-1 for the sheet's irradiance in W/m^2.
    """
    if int(max_order) < 2:
        raise ValueError(f"light_trace max_order must be >= 2, got {max_order}")
    if int(n_photons) < 1:
        raise ValueError(f"light_trace n_photons must be >= 1, got {n_photons}")
    if int(forward_chain) not in (2, 3, 4):
        raise ValueError(f"light_trace forward_chain must be 2, 3 or 4, got {forward_chain}")
    chain = int(forward_chain)
    if not 0 < rr_survival <= 1:
        raise ValueError(f"light_trace rr_survival must be in (0, 1], got {rr_survival}")
    rows, cols = (int(v) for v in camera.shape)
    mi = import_mitsuba(variant)

    phase = phase_for(mi, medium)
    med = phase.med  # one Dr.Jit copy of the grids

    V = mi.ScalarVector3f

    e_n = V(*map(float, sheet.e_normal))
    # placements that follow the snapshot: opaque (opaque_float)
    c_sh = opaque_point(mi, sheet.center)
    cam_dir = V(*map(float, camera.camera_dir))
    e_col = V(*map(float, camera.e_col))
    e_row = V(*map(float, camera.e_row))
    img_o = opaque_point(mi, camera.image_origin)
    pos = opaque_point(mi, camera.camera_position)
    pix = float(camera.pixel_size)
    D = float(camera.camera_distance)
    tele = camera.projection == "telecentric"
    lens_tan = float(camera.lens_tan)
    # the principal point (image centre) relative to the pinhole, in the object plane's axes
    c0 = (np.asarray(camera.image_origin, float) - np.asarray(camera.camera_position, float)
          + 0.5 * pix * (cols * np.asarray(camera.e_col, float) + rows * np.asarray(camera.e_row, float)))
    c0_col = opaque_float(mi, c0 @ np.asarray(camera.e_col, float))
    c0_row = opaque_float(mi, c0 @ np.asarray(camera.e_row, float))
    a_pix = opaque_float(mi, pix * pix)
    pix, D = opaque_float(mi, pix), opaque_float(mi, D)
    cut = 2.0 if cos_cut is None else float(cos_cut)
    two_step = cos_cut is not None
    gw = med.lobe_class_weights  # of the camera-lobe proposal
    max_order = int(max_order)
    rr_order = int(rr_order)
    p_rr = float(rr_survival)

    # float64 sums: atomic adds from many threads land in any order, and float64 keeps the
    # result reproducible to float32 precision (the image is rounded to float32 at the end)
    image = dr.zeros(mi.Float64, rows * cols)
    rng_np = np.random.default_rng([int(seed), 0x5EED])
    done = 0
    b_index = 0
    while done < n_photons:
        n = min(int(batch), int(n_photons) - done)
        pts, w0 = _emission(sheet, medium, n, rng_np)
        if pts.shape[0] == 0:
            break
        w0 = w0 * n / float(n_photons)  # each batch's photons are 1 / n_photons of the power
        w0 = _jit_float(mi, w0)
        x = mi.Point3f(*[_jit_float(mi, pts[:, i]) for i in range(3)])
        d = mi.Vector3f(*map(float, sheet.e_sheet))
        d = dr.zeros(mi.Vector3f, n) + d
        # opaque seeds: a literal would be compiled into the kernel (a new kernel per seed)
        state0 = dr.opaque(mi.UInt64, (int(seed) * 2654435761 + b_index) % (1 << 63))
        rng = mi.PCG32(n, initstate=state0, initseq=dr.arange(mi.UInt64, n) + dr.opaque(mi.UInt64, done))

        def lens_dir(rng, x, active):
            """A camera ray direction (into the scene) for a point x: the chief ray through
            x, tilted to a uniform point of the lens's tan-disk."""
            d0 = -mi.Vector3f(cam_dir) if tele else dr.normalize(x - pos)
            if lens_tan <= 0:
                return d0
            r = lens_tan * dr.sqrt(rng.next_float32(active))
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * rng.next_float32(active))
            fr = mi.Frame3f(d0)
            return dr.normalize(d0 + fr.s * (r * c_phi) + fr.t * (r * s_phi))

        def splat(y, d2, value, active):
            """Add ``value`` (w x phase x albedo terms) of a last vertex y seen along the
            camera ray direction d2 to the pixel where that ray meets the mid-plane."""
            dn = dr.dot(d2, e_n)
            act = active & (dr.abs(dn) > 1e-6)
            t_f = dr.dot(y - c_sh, e_n) / dr.select(act, dn, 1.0)
            f = y - d2 * t_f  # where the ray meets the sheet mid-plane
            if tele:
                rel = f - img_o
                col = dr.dot(rel, e_col) / pix
                row = dr.dot(rel, e_row) / pix
                jac = abs(float(np.dot(camera.camera_dir, sheet.e_normal)))  # dA_obj / dA_mid
            else:
                v = f - pos
                dep = dr.dot(v, -mi.Vector3f(cam_dir))
                act &= dep > 0
                sc = D / dr.select(act, dep, 1.0)
                col = 0.5 * cols + (dr.dot(v, e_col) * sc - c0_col) / pix
                row = 0.5 * rows + (dr.dot(v, e_row) * sc - c0_row) / pix
                df = dr.normalize(v)
                cf = dr.abs(dr.dot(df, -mi.Vector3f(cam_dir)))
                # the rays of one lens point diverge from the pinhole: volume ~ t^2 (t = |y - c|)
                jac = D * D * dr.abs(dr.dot(df, e_n)) / dr.maximum(dr.squared_norm(y - pos) * cf * cf * cf, 1e-30)
            ic = mi.Int32(dr.floor(col))
            ir = mi.Int32(dr.floor(row))
            act &= (ic >= 0) & (ic < cols) & (ir >= 0) & (ir < rows) & (value > 0)
            tau = med.optical_depth(med.to_voxel(y), med.dir_to_voxel(-d2), mi.Float(0.0),
                                    mi.Float(dr.inf), act)
            c = value * dr.exp(-tau) * jac / (a_pix * dr.maximum(dr.abs(dn), 1e-6))
            idx = mi.UInt32(dr.select(act, ir * cols + ic, 0))
            dr.scatter_reduce(dr.ReduceOp.Add, image, mi.Float64(c), idx, act & (c > 0))

        def lobe_sample(rng, axis, active):
            """A direction from the camera-lobe proposal about ``axis``: a size class drawn
            with the weights ``gw``, then that class's phase function. Returns (direction,
            its cosine to ``axis``)."""
            u_k = rng.next_float32(active)
            k_sel = mi.UInt32(0)
            acc = 0.0
            for k in range(med.K - 1):
                acc += gw[k]
                k_sel += mi.UInt32(dr.select(u_k >= acc, 1, 0))
            k_sel = dr.minimum(k_sel, med.K - 1)
            mu_s = med.sample_mu(k_sel, rng.next_float32(active), active)
            sin_t = dr.safe_sqrt(1.0 - mu_s * mu_s)
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * rng.next_float32(active))
            return mi.Frame3f(axis).to_world(mi.Vector3f(sin_t * c_phi, sin_t * s_phi, mu_s)), mu_s

        def phase_sample(rng, p, d_in, active, draw=None):
            """A direction from the phase function at p for light arriving along d_in, and
            its sampling weight (value / pdf); the random numbers are drawn on the lanes
            ``draw`` (default ``active``)."""
            draw = active if draw is None else draw
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = p
            mei.wi = -d_in
            mei.sh_frame = mi.Frame3f(-d_in)
            s1 = rng.next_float32(draw)
            s2 = mi.Point2f(rng.next_float32(draw), rng.next_float32(draw))
            wo, pw, _ = phase.sample(ctx, mei, s1, s2, active)
            return wo, pw

        def lobe_pdf(mu):
            """Density (1/sr) of :func:`lobe_sample` at cosine ``mu`` to its axis."""
            pk = med.class_pdfs(mu)
            q = mi.Float(0.0)
            for k in range(med.K):
                q += gw[k] * pk[k]
            return q

        def connect(rng, x, d, w, order, active):
            """The collision at x (photon arriving along d, weight w after the albedo) seen by
            the camera: (a) directly, for a side scattering (mu < cut, orders >= 2); (b)
            through one more scattering y inside the camera's forward cone, for a side
            scattering at x (orders >= 1)."""
            wts, total = phase.class_weights(x, active)
            d2 = lens_dir(rng, x, active)
            if tele:
                def ray_to(v):  # the camera ray through the same lens point and vertex v
                    return d2
            else:  # the lens point: where the ray through x along d2 meets the lens plane
                t_l = dr.dot(x - pos, mi.Vector3f(cam_dir)) / dr.dot(d2, mi.Vector3f(cam_dir))
                lens_pt = x - d2 * t_l

                def ray_to(v):
                    return dr.normalize(v - lens_pt)
            mu = dr.dot(d, -d2)
            act_a = active & (order >= 2) & (mu < cut)
            val, _ = phase.value_pdf(wts, total, mu)
            splat(x, d2, w * val, act_a)
            if not two_step:
                return
            # (b): direction w1 from the class mixture about the camera-ward direction -d2
            to_cam = -d2
            w1, mu_s = lobe_sample(rng, to_cam, active)
            q = lobe_pdf(dr.dot(w1, to_cam))
            mu_x = dr.dot(d, w1)
            # (b) adds a scattering: only below the order cap
            act_y = active & (order < max_order) & (mu_x < cut) & (q > 0)
            if chain < 3 and tele:  # (b) alone: y must scatter forward toward the camera
                act_y &= mu_s >= cut
            val_x, _ = phase.value_pdf(wts, total, mu_x)
            hit, y = med.free_flight(x, w1, rng.next_float32(act_y), act_y)
            act_y &= hit
            d2y = ray_to(y)
            mu_yc = dr.dot(w1, -d2y)
            act_b = act_y & (mu_yc >= cut)  # y scatters forward to the camera
            wy, ty = phase.class_weights(y, act_y)
            val_y, _ = phase.value_pdf(wy, ty, mu_yc)
            wq = w * val_x / dr.select(q > 0, q, 1.0)  # photon weight after x's side scattering
            value = wq * med.albedo(y, act_b) * val_y
            splat(y, d2y, value, act_b)
            if chain < 3:
                return
            # (c), (d): the chain goes on through forward scatterings, one vertex per step
            # (forward_chain - 2 steps), each vertex v seen by the camera when it scatters
            # forward to it. The direction at v from a one-sample MIS mixture of the camera
            # lobe (which follows the next vertex's diffraction peak) and v's own phase
            # function about the incoming direction (which follows v's): each of p(v) / m and
            # p(next) / q stays bounded where its proposal is used. (w1 itself may leave the
            # camera's cone: only the chain's forward scatterings count)
            v, w_in, wv, tv, wt, act_v = y, w1, wy, ty, wq, act_y
            for step in range(1, chain - 1):
                last = step == chain - 2
                act_n = act_v & (order + step < max_order)
                pick_cam = rng.next_float32(act_n) < MIX_CAMERA
                w_cam, _ = lobe_sample(rng, to_cam, act_n)
                w_loc, _ = phase_sample(rng, v, w_in, act_n & ~pick_cam, draw=act_n)
                w_nx = dr.normalize(dr.select(pick_cam, w_cam, w_loc))
                mu_v = dr.dot(w_in, w_nx)
                q2 = lobe_pdf(dr.dot(w_nx, to_cam))  # about the camera-lobe proposal's own axis
                val_vv, pdf_vv = phase.value_pdf(wv, tv, mu_v)
                m = MIX_CAMERA * q2 + (1.0 - MIX_CAMERA) * pdf_vv
                act_n &= (mu_v >= cut) & (m > 0)
                if tele and last:  # the chain's end must scatter forward toward the camera
                    act_n &= dr.dot(w_nx, to_cam) >= cut
                hit_n, v_nx = med.free_flight(v, w_nx, rng.next_float32(act_n), act_n)
                act_n &= hit_n
                wt = wt * med.albedo(v, act_n) * val_vv / dr.select(m > 0, m, 1.0)
                d2n = ray_to(v_nx)
                mu_cam = dr.dot(w_nx, -d2n)
                act_s = act_n & (mu_cam >= cut)
                wn, tn = phase.class_weights(v_nx, act_n)
                val_n, _ = phase.value_pdf(wn, tn, mu_cam)
                splat(v_nx, d2n, wt * med.albedo(v_nx, act_s) * val_n, act_s)
                v, w_in, wv, tv, act_v = v_nx, w_nx, wn, tn, act_n

        ctx_sampler = mi.load_dict({"type": "independent"})
        ctx = mi.PhaseFunctionContext(ctx_sampler)

        # the first flight is forced to collide (the emission weights divide out 1 - T)
        hit0, x, wf = med.forced_flight(x, d, rng.next_float32(), mi.Bool(True))

        def cond(rng, x, d, w, order, alive):
            return alive

        def body(rng, x, d, w, order, alive):
            first = order == 0
            u = rng.next_float32(alive & ~first)
            hit, xn = med.free_flight(x, d, u, alive & ~first)
            alive = alive & (hit | first)
            x = dr.select(alive & ~first, xn, x)
            order = dr.select(alive, order + 1, order)
            w = dr.select(alive, w * med.albedo(x, alive), w)
            connect(rng, x, d, w, order, alive)
            alive &= order < max_order
            if rr_order < max_order:
                rr = alive & (order >= rr_order)
                alive &= ~rr | (rng.next_float32(rr) < p_rr)
                w = dr.select(rr, w / p_rr, w)
            wo, pw = phase_sample(rng, x, d, alive)
            w = dr.select(alive, w * pw.x, w)
            d = dr.select(alive, wo, d)
            alive &= w > 0
            return rng, mi.Point3f(x), mi.Vector3f(d), w, order, alive

        state = (rng, mi.Point3f(x), d, w0 * wf, mi.UInt32(0), mi.Bool(hit0))
        dr.while_loop(state, cond, body)
        dr.eval(image)
        done += n
        b_index += 1
    return np.array(image, dtype=np.float64).astype(np.float32).astype(np.float64).reshape(rows, cols)
