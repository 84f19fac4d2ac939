"""OpenFOAM ``polyMesh`` geometry and barycentric -> Cartesian particle positions.

Follows ``primitiveMesh`` (face/cell centres), ``polyMeshTetDecomposition::findFaceBasePts``
and ``tetIndices::tet`` for a static mesh, as ``particle::position()`` does.
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path

import numpy as np

from mitsuspray.io.common import SnapshotReadError
from mitsuspray.io.openfoam.foamfile import (
    SKIP_BLANKS,
    FoamFile,
    ascii_list_body,
    find_foam_file,
    list_start,
    read_field,
    read_foam_file,
    read_list,
)

__all__ = ["PolyMesh"]

# --------------------------------------------------------------------------- mesh


class PolyMesh:
    """The parts of an OpenFOAM ``polyMesh`` needed to locate particles.

    Geometry follows OpenFOAM's ``primitiveMesh`` (face centres and areas by triangle
    decomposition about the point average, cell centres from face pyramids about the
    average of face centres) so that barycentric coordinates map back exactly.
    """

    def __init__(self, points, face_offsets, face_labels, owner, neighbour, source=""):
        self.points = np.asarray(points, dtype=np.float64)
        self.face_offsets = np.asarray(face_offsets, dtype=np.int64)
        self.face_labels = np.asarray(face_labels, dtype=np.int64)
        self.owner = np.asarray(owner, dtype=np.int64)
        self.neighbour = np.asarray(neighbour, dtype=np.int64)
        self.source = str(source)
        self.n_faces = len(self.face_offsets) - 1
        if len(self.owner) != self.n_faces:
            raise SnapshotReadError(
                f"{source}: 'owner' has {len(self.owner)} entries, 'faces' has {self.n_faces} faces")
        if len(self.neighbour) > self.n_faces:
            raise SnapshotReadError(f"{source}: 'neighbour' is longer than 'faces'")
        if len(self.face_labels) and (self.face_labels.max() >= len(self.points) or self.face_labels.min() < 0):
            raise SnapshotReadError(f"{source}: 'faces' refers to points outside 'points' ({len(self.points)})")
        self.n_cells = int(max(self.owner.max(initial=-1), self.neighbour.max(initial=-1)) + 1)
        self.face_size = np.diff(self.face_offsets)

    @classmethod
    def read(cls, mesh_dir: str | Path) -> "PolyMesh":
        d = Path(mesh_dir)
        files = {}
        for name in ("points", "faces", "owner", "neighbour"):
            f = find_foam_file(d, name)
            if f is None:
                raise SnapshotReadError(f"{d}: mesh file {name!r} not found (needed to convert barycentric positions)")
            files[name] = f
        points = read_field(files["points"], "points", 3)
        offsets, labels = _read_faces(files["faces"])
        owner = read_field(files["owner"], "owner", 1).astype(np.int64)
        neighbour = read_field(files["neighbour"], "neighbour", 1).astype(np.int64)
        return cls(points, offsets, labels, owner, neighbour, source=d)

    # -- geometry (primitiveMeshFaceCentresAndAreas.C, primitiveMeshCellCentresAndVols.C)
    @cached_property
    def _face_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        ctr = np.zeros((self.n_faces, 3))
        area = np.zeros((self.n_faces, 3))
        p = self.points
        for k in np.unique(self.face_size):
            idx = np.nonzero(self.face_size == k)[0]
            cols = self.face_offsets[idx][:, None] + np.arange(k)[None, :]
            fp = p[self.face_labels[cols]]  # (m, k, 3)
            if k == 3:
                ctr[idx] = (1.0 / 3.0) * (fp[:, 0] + fp[:, 1] + fp[:, 2])
                area[idx] = 0.5 * np.cross(fp[:, 1] - fp[:, 0], fp[:, 2] - fp[:, 0])
                continue
            fcen = fp.sum(axis=1) / k
            nxt = np.roll(fp, -1, axis=1)
            c = fp + nxt + fcen[:, None, :]
            nvec = np.cross(nxt - fp, fcen[:, None, :] - fp)
            a = np.linalg.norm(nvec, axis=2)
            sum_n = nvec.sum(axis=1)
            sum_a = a.sum(axis=1)
            sum_ac = (a[:, :, None] * c).sum(axis=1)
            small = sum_a < 1e-150  # ROOTVSMALL
            with np.errstate(invalid="ignore", divide="ignore"):
                ctr[idx] = np.where(small[:, None], fcen, (1.0 / 3.0) * sum_ac / sum_a[:, None])
            area[idx] = np.where(small[:, None], 0.0, 0.5 * sum_n)
        return ctr, area

    @cached_property
    def cell_centres(self) -> np.ndarray:
        fc, fa = self._face_geometry
        own, nei = self.owner, self.neighbour
        nin = len(nei)
        nc = self.n_cells
        cest = np.zeros((nc, 3))
        nfaces = np.bincount(own, minlength=nc) + np.bincount(nei, minlength=nc)
        for j in range(3):
            cest[:, j] = np.bincount(own, fc[:, j], nc) + np.bincount(nei, fc[:nin, j], nc)
        cest /= np.maximum(nfaces, 1)[:, None]
        pyr_own = np.einsum("ij,ij->i", fa, fc - cest[own])
        pyr_nei = np.einsum("ij,ij->i", fa[:nin], cest[nei] - fc[:nin])
        pc_own = 0.75 * fc + 0.25 * cest[own]
        pc_nei = 0.75 * fc[:nin] + 0.25 * cest[nei]
        vol = np.bincount(own, pyr_own, nc) + np.bincount(nei, pyr_nei, nc)
        cc = np.zeros((nc, 3))
        for j in range(3):
            cc[:, j] = np.bincount(own, pyr_own * pc_own[:, j], nc) + np.bincount(nei, pyr_nei * pc_nei[:, j], nc)
        ok = np.abs(vol) > 1e-300  # VSMALL
        cc[ok] /= vol[ok, None]
        cc[~ok] = cest[~ok]
        return cc

    def _face_points(self, faces, local):
        return self.points[self.face_labels[self.face_offsets[faces] + local]]

    @cached_property
    def tet_base_points(self) -> np.ndarray:
        """Local index of each face's tet base point (``polyMeshTetDecomposition::findFaceBasePts``).

        The first face point whose fan of tets has quality > minTetQuality (1e-15) on
        both sides; -1 if none. Faces on processor patches are checked from the owner side
        only (the neighbour's centre lives on another processor); this differs from OpenFOAM
        only for faces whose first point already makes a degenerate tet.
        """
        tol = 1e-15
        cc = self.cell_centres
        base = np.full(self.n_faces, -1, dtype=np.int64)
        nin = len(self.neighbour)
        todo = np.arange(self.n_faces)
        max_k = int(self.face_size.max(initial=0))
        for b in range(max_k):
            todo = todo[self.face_size[todo] > b]
            if todo.size == 0:
                break
            qmin = np.full(todo.size, np.inf)
            k = self.face_size[todo]
            base_pt = self._face_points(todo, np.full(todo.size, b))
            for t in range(1, max_k - 1):
                sel = t < k - 1
                if not sel.any():
                    break
                f = todo[sel]
                kk = k[sel]
                a_loc = (t + b) % kk
                b_loc = (a_loc + 1) % kk
                pa = self._face_points(f, a_loc)
                pb = self._face_points(f, b_loc)
                q = _tet_quality(cc[self.owner[f]], base_pt[sel], pa, pb)
                internal = f < nin
                if internal.any():
                    fi = f[internal]
                    qn = _tet_quality(cc[self.neighbour[fi]], base_pt[sel][internal], pb[internal], pa[internal])
                    q[internal] = np.minimum(q[internal], qn)
                qmin[sel] = np.minimum(qmin[sel], q)
            good = qmin > tol
            base[todo[good]] = b
            todo = todo[~good]
        return base

    def barycentric_to_cartesian(self, coords, celli, tetfacei, tetpti) -> np.ndarray:
        """``particle::position()`` for a static mesh: (a, b, c, d) weights of
        (cell centre, face base point, face point, next face point); the two face points
        swap when the particle's cell is not the face owner (``tetIndices::faceTriIs``)."""
        celli = np.asarray(celli, dtype=np.int64)
        f = np.asarray(tetfacei, dtype=np.int64)
        t = np.asarray(tetpti, dtype=np.int64)
        src = self.source
        if len(celli) and (celli.min() < 0 or celli.max() >= self.n_cells):
            raise SnapshotReadError(f"{src}: particle cell index outside the mesh ({self.n_cells} cells)")
        if len(f) and (f.min() < 0 or f.max() >= self.n_faces):
            raise SnapshotReadError(f"{src}: particle tetFacei outside the mesh ({self.n_faces} faces)")
        k = self.face_size[f]
        if len(t) and (t.min() < 1 or np.any(t > k - 2)):
            raise SnapshotReadError(f"{src}: particle tetPti outside 1..nFacePoints-2")
        nin = len(self.neighbour)
        own_f = self.owner[f] == celli
        nei_f = np.zeros_like(own_f)
        inner = f < nin
        nei_f[inner] = self.neighbour[f[inner]] == celli[inner]
        if not (own_f | nei_f).all():  # another mesh, or renumbered cells: positions would be wrong
            i = int(np.argmin(own_f | nei_f))
            raise SnapshotReadError(
                f"{src}: particle {i}: tetFacei {int(f[i])} is not a face of its cell {int(celli[i])}, "
                f"so the barycentric coordinates do not belong to this mesh ({self.n_cells} cells); "
                "use the case's own constant/polyMesh (or the positions file)")
        w = np.asarray(coords, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 4:
            raise SnapshotReadError(f"{src}: barycentric coordinates must be 4 numbers per particle, "
                                    f"got shape {w.shape}")
        off = (w.min(axis=1) < -BARYCENTRIC_TOLERANCE) | (np.abs(w.sum(axis=1) - 1) > BARYCENTRIC_TOLERANCE)
        if off.any():
            i = int(np.argmax(off))
            raise SnapshotReadError(
                f"{src}: particle {i}: barycentric coordinates {w[i].tolist()} are not weights "
                f"(each >= 0, sum 1, to {BARYCENTRIC_TOLERANCE:g}); the coordinates file is corrupt "
                "or not barycentric")
        base = self.tet_base_points[f]
        base = np.where(base < 0, 0, base)
        a_loc = (t + base) % k
        b_loc = (a_loc + 1) % k
        swap = self.owner[f] != celli
        a_loc, b_loc = np.where(swap, b_loc, a_loc), np.where(swap, a_loc, b_loc)
        P0 = self.cell_centres[celli]
        P1 = self._face_points(f, base)
        P2 = self._face_points(f, a_loc)
        P3 = self._face_points(f, b_loc)
        return w[:, 0:1] * P0 + w[:, 1:2] * P1 + w[:, 2:3] * P2 + w[:, 3:4] * P3


#: Slack of the barycentric weights (each >= -tol, sum within tol of 1): tracking leaves
#: round-off of ~1e-15 on them; a corrupt or foreign file misses by far more.
BARYCENTRIC_TOLERANCE = 1e-6


def _tet_quality(a, b, c, d) -> np.ndarray:
    """``tetrahedron::quality()``: signed volume / (8/(9 sqrt 3) R^3), R circumradius."""
    ab, ac, ad = b - a, c - a, d - a
    vol = np.einsum("ij,ij->i", np.cross(ab, ac), ad) / 6.0
    # circumradius (tetrahedronI.H)
    lam = np.einsum("ij,ij->i", ad, ad) - np.einsum("ij,ij->i", ab, ad)
    mu = np.einsum("ij,ij->i", ac, ac) - np.einsum("ij,ij->i", ab, ac)
    ba = np.cross(ac, ab)
    ca = np.cross(ad, ab)
    num = lam[:, None] * ba - mu[:, None] * ca
    denom = np.einsum("ij,ij->i", ad, ba)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.linalg.norm(0.5 * ab + num / (2 * denom[:, None]), axis=1)
    r = np.where(np.abs(denom) < 1e-150, 1e15, np.minimum(r, 1e15))
    return vol / (8.0 / (9.0 * np.sqrt(3.0)) * r**3 + 1e-150)


def _read_faces(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``faces``: ASCII faceList ``N(k(a b ..) ..)`` or binary faceCompactList (offsets, labels)."""
    ff = read_foam_file(path)
    if ff.binary or ff.foam_class == "faceCompactList" and not _looks_like_facelist(ff):
        offsets, p = read_list(ff, 0, "faces (offsets)", 1, is_label=True)
        labels, _ = read_list(ff, p, "faces (labels)", 1, is_label=True)
        offsets = offsets.astype(np.int64)
        labels = labels.astype(np.int64)
        if len(offsets) == 0 or offsets[-1] != len(labels):
            raise SnapshotReadError(f"{path}: faceCompactList offsets do not match its {len(labels)} labels")
        return offsets, labels
    n, delim, p = list_start(ff, 0, "faces")
    text = ascii_list_body(ff, p, "faces", n)
    nums = np.array(text.replace(b"(", b" ").replace(b")", b" ").split(), dtype=np.int64)
    # fast path: all faces the same size k -> records of k+1 numbers
    if n > 0:
        k0 = int(nums[0])
        if len(nums) == n * (k0 + 1) and np.all(nums[:: k0 + 1] == k0):
            rec = nums.reshape(n, k0 + 1)
            return np.arange(n + 1, dtype=np.int64) * k0, rec[:, 1:].ravel()
    sizes = np.empty(n, dtype=np.int64)
    starts = np.empty(n, dtype=np.int64)
    i = 0
    lst = nums.tolist()
    try:
        for f in range(n):
            k = lst[i]
            sizes[f] = k
            starts[f] = i + 1
            i += k + 1
    except IndexError:
        raise SnapshotReadError(f"{path}: faces list ends early (truncated file?)") from None
    if i != len(lst):
        raise SnapshotReadError(f"{path}: faces list holds {len(lst) - i} extra numbers")
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    idx = np.repeat(starts - offsets[:-1], sizes) + np.arange(offsets[-1])
    return offsets, nums[idx]


def _looks_like_facelist(ff: FoamFile) -> bool:
    n, delim, p = list_start(ff, 0, "faces")
    q = SKIP_BLANKS.match(ff.body, p).end()
    return re.match(rb"\d+\s*\(", ff.body[q:q + 16]) is not None
