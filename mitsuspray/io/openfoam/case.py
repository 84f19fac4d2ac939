"""OpenFOAM case layout: time directories, clouds, decomposed ``processor*`` cases, and
:class:`OpenFOAMCase`, which reads one time's cloud into a :class:`~mitsuspray.parcels.ParcelCloud`.
"""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from mitsuspray.parcels import ParcelCloud
from mitsuspray.io.common import FIELD_MAP, SnapshotReadError
from mitsuspray.io.checks import check_values
from mitsuspray.io.times import nearest_time_index
from mitsuspray.io.openfoam.foamfile import find_foam_file, read_field, read_positions
from mitsuspray.io.openfoam.injector import read_cloud_output_properties, read_injector, several_injectors_error
from mitsuspray.io.openfoam.mesh import PolyMesh

__all__ = ["OpenFOAMCase", "is_openfoam_case", "locate_case_root"]

# --------------------------------------------------------------------------- case layout


def _time_value(name: str) -> float | None:
    try:
        v = float(name)
    except ValueError:
        return None
    return v if np.isfinite(v) else None


def is_openfoam_case(path: Path) -> bool:
    """Whether ``path`` is a directory with ``system/``, ``constant/`` or ``processor*/``."""
    path = Path(path)
    if not path.is_dir():
        return False
    if (path / "system").is_dir() or (path / "constant").is_dir():
        return True
    return any(p.name.startswith("processor") for p in path.iterdir() if p.is_dir())


def _time_dirs(root: Path) -> dict[str, float]:
    out = {}
    if root.is_dir():
        for p in root.iterdir():
            if p.is_dir():
                v = _time_value(p.name)
                if v is not None:
                    out[p.name] = v
    return out


def _same_time_names(names: dict[str, float]) -> dict[float, list[str]]:
    """{time: [names]} for times written under more than one directory name (0.001, 0.0010)."""
    by_value: dict[float, list[str]] = {}
    for name, v in names.items():
        by_value.setdefault(v, []).append(name)
    return {v: sorted(n) for v, n in by_value.items() if len(n) > 1}


def _processor_dirs(case: Path) -> list[Path]:
    procs = [p for p in case.iterdir() if p.is_dir() and re.fullmatch(r"processor\d+", p.name)]
    return sorted(procs, key=lambda p: int(p.name[9:]))


def _cloud_dirs(time_dir: Path) -> list[str]:
    lag = time_dir / "lagrangian"
    if not lag.is_dir():
        return []
    return sorted(p.name for p in lag.iterdir() if p.is_dir())


def locate_case_root(path: Path) -> tuple[Path, str | None, str | None]:
    """(case root, time name or None, cloud or None) of a case dir, ``<case>/<time>`` or
    ``<case>/<time>/lagrangian/<cloud>``."""
    path = Path(path)
    if path.parent.name == "lagrangian" and _time_value(path.parent.parent.name) is not None:
        return path.parent.parent.parent, path.parent.parent.name, path.name
    if _time_value(path.name) is not None and (path / "lagrangian").is_dir():
        return path.parent, path.name, None
    return path, None, None


class OpenFOAMCase:
    """An OpenFOAM case directory with Lagrangian output (reconstructed or decomposed)."""

    def __init__(self, path, cloud: str | None = None, positions: str = "auto"):
        root, tname, cloud_from_path = locate_case_root(Path(path))
        if not root.is_dir():
            raise SnapshotReadError(f"{path}: not a directory (expected an OpenFOAM case)")
        self.path = root
        self.positions_mode = positions
        if positions not in ("auto", "cartesian", "barycentric"):
            raise ValueError(f"positions={positions!r}: expected 'auto', 'cartesian' or 'barycentric'")
        self._procs = _processor_dirs(root)
        # time name -> value, per location (top level has priority over processors)
        self._top = _time_dirs(root)
        # the union over processors: a time missing on some processor is reported when read
        self._proc_dirs = [_time_dirs(pd) for pd in self._procs]
        self._proc_times = {k: v for names in self._proc_dirs for k, v in names.items()}
        self._ambiguous = {**_same_time_names(self._proc_times), **_same_time_names(self._top)}
        clouds: set[str] = set()
        for t in self._top:
            clouds.update(_cloud_dirs(root / t))
        for t in self._proc_times:
            for pd in self._procs:
                clouds.update(_cloud_dirs(pd / t))
        cloud = cloud or cloud_from_path
        if cloud is None:
            if len(clouds) == 1:
                cloud = next(iter(clouds))
            elif not clouds:
                raise SnapshotReadError(f"{root}: no time directory holds lagrangian/<cloud>/ data")
            else:
                raise SnapshotReadError(
                    f"{root}: several clouds {sorted(clouds)}; choose one with cloud=NAME")
        elif clouds and cloud not in clouds:
            raise SnapshotReadError(f"{root}: no cloud {cloud!r}; the case holds {sorted(clouds)}")
        self.cloud = cloud
        self._time_names: dict[float, tuple[str, bool]] = {}
        for name, v in self._proc_times.items():
            if any((pd / name / "lagrangian" / cloud).is_dir() for pd in self._procs):
                self._time_names[v] = (name, True)
        for name, v in self._top.items():
            if (root / name / "lagrangian" / cloud).is_dir():
                self._time_names[v] = (name, False)
        self.injector = read_injector(root, cloud)
        self.default_time = _time_value(tname) if tname else None

    @property
    def times(self) -> list[float]:
        """Times (s) that hold data for the cloud, ascending."""
        return sorted(self._time_names)

    def time_name(self, time: float) -> tuple[str, bool]:
        times = self.times
        if not times:
            raise SnapshotReadError(f"{self.path}: cloud {self.cloud!r} has no time directories")
        i = nearest_time_index(times, time)
        if i is None:
            near = ", ".join(f"{t:g}" for t in times[:20]) + (" ..." if len(times) > 20 else "")
            raise SnapshotReadError(
                f"{self.path}: time {time:g} s does not exist for cloud {self.cloud!r}; times: {near}")
        if times[i] in self._ambiguous:
            raise SnapshotReadError(
                f"{self.path}: time {times[i]:g} s is written under several directory names "
                f"{self._ambiguous[times[i]]}; remove or rename all but one")
        return self._time_names[times[i]]

    def _mesh(self, region_root: Path, time_name: str) -> PolyMesh:
        for d in (region_root / time_name / "polyMesh", region_root / "constant" / "polyMesh"):
            if find_foam_file(d, "faces") is not None:
                return _cached_mesh(d)
        raise SnapshotReadError(
            f"{region_root}: barycentric particle positions need the case mesh, but neither "
            f"{region_root / 'constant' / 'polyMesh'} nor {region_root / time_name / 'polyMesh'} "
            "holds points/faces/owner/neighbour; read a case directory with its mesh, or write "
            "Cartesian positions (OpenFOAM.com: writeLagrangianPositions)"
        )

    def snapshot(self, time: float | None = None, **kw) -> ParcelCloud:
        if time is None:
            time = self.default_time if self.default_time is not None else (self.times[-1] if self.times else None)
            if time is None:
                raise SnapshotReadError(f"{self.path}: cloud {self.cloud!r} has no time directories")
        name, decomposed = self.time_name(float(time))
        regions = self._procs if decomposed else [self.path]
        if decomposed:
            missing = [pd.name for pd, names in zip(self._procs, self._proc_dirs) if name not in names]
            if missing:
                have = [pd.name for pd, names in zip(self._procs, self._proc_dirs) if name in names]
                raise SnapshotReadError(
                    f"{self.path}: time {name}: {', '.join(missing)} has no {name}/ directory "
                    f"(present in {', '.join(have)}); a decomposed case needs every time on every "
                    "processor (incomplete copy or a run still writing?)")
        parts = []
        for reg in regions:
            cdir = reg / name / "lagrangian" / self.cloud
            if cdir.is_dir():
                parts.append(self._read_cloud_dir(reg, name, cdir))
        if not parts:
            raise SnapshotReadError(f"{self.path}: time {name}: no lagrangian/{self.cloud} directory")
        fields = {}
        keys = set(parts[0])
        for part in parts[1:]:
            keys &= set(part)
        for k in keys:
            if k.startswith("_"):
                continue
            fields[k] = np.concatenate([p[k] for p in parts]) if len(parts) > 1 else parts[0][k]
        if decomposed:
            source = str(self.path / f"processor*/{name}/lagrangian/{self.cloud}")
        else:
            source = str(self.path / name / "lagrangian" / self.cloud)
        origin, axis = kw.pop("origin", None), kw.pop("axis", None)
        inj = self.injector
        meta = {"format": "openfoam", "case": str(self.path), "cloud": self.cloud, "time_name": name,
                "decomposed": decomposed, "n_processors": len(regions) if decomposed else 0,
                "positions_from": parts[0]["_positions_from"], "fields": parts[0]["_fields"]}
        if inj:
            meta["injector"] = inj
            if "SOI" in inj:
                meta["time_after_soi_s"] = float(time) - inj["SOI"]
        meta.update(read_cloud_output_properties(
            (self.path if not decomposed else regions[0]) / name / "uniform" / "lagrangian" / self.cloud,
            self.cloud))
        if inj.get("injectors") and (origin is None or axis is None):
            raise SnapshotReadError(several_injectors_error(inj))
        if origin is None and inj.get("position") is not None:
            origin = inj["position"]
        if axis is None and inj.get("direction") is not None:
            axis = inj["direction"]
        return ParcelCloud(
            position=fields["position"], diameter=fields["diameter"], count=fields["count"],
            velocity=fields.get("velocity"), temperature=fields.get("temperature"),
            density=fields.get("density"), time=float(time), source=source,
            origin=origin, axis=axis, metadata=meta, **kw,
        )

    def _read_cloud_dir(self, region_root: Path, time_name: str, cdir: Path) -> dict:
        out: dict = {}
        cart = find_foam_file(cdir, "positions")
        bary = find_foam_file(cdir, "coordinates")
        raw = None
        mode = self.positions_mode
        cand = []
        if mode in ("auto", "cartesian") and cart is not None:
            cand.append(cart)
        if mode in ("auto", "barycentric") and bary is not None:
            cand.append(bary)
        if mode == "barycentric" and cart is not None:
            cand.append(cart)  # Foundation v5+: barycentric data in 'positions'
        # parse the field files concurrently: decompression and pyarrow's parser release the GIL
        wanted = []
        for name, attr in FIELD_MAP.items():
            f = find_foam_file(cdir, name)
            if f is None:
                if attr in ("diameter", "count"):
                    raise SnapshotReadError(
                        f"{cdir}: missing field {name!r} (parcel {attr}); expected file {cdir / name}")
                continue
            wanted.append((name, attr, f))
        with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
            futures = {attr: pool.submit(read_field, f, name, 3 if attr == "velocity" else 1)
                       for name, attr, f in wanted}
            for f in cand:
                raw = read_positions(f)
                if mode == "cartesian" and raw.kind != "cartesian":
                    raw = None
                    continue
                if mode == "barycentric" and raw.kind != "barycentric":
                    raw = None
                    continue
                break
            if raw is None:
                want = {"auto": "'positions' or 'coordinates'", "cartesian": "Cartesian 'positions'",
                        "barycentric": "barycentric 'coordinates' (or v5+ 'positions')"}[mode]
                raise SnapshotReadError(f"{cdir}: missing field {want} (particle positions)")
            arrays = {attr: fut.result() for attr, fut in futures.items()}
        n = len(raw.values)
        if raw.kind == "barycentric":
            mesh = self._mesh(region_root, time_name)
            pos = mesh.barycentric_to_cartesian(raw.values, raw.celli, raw.tetfacei, raw.tetpti)
        else:
            pos = raw.values
        out["position"] = pos
        out["_positions_from"] = raw.path.name
        out["_fields"] = sorted(p.name.removesuffix(".gz") for p in cdir.iterdir() if p.is_file())
        for name, attr, f in wanted:
            arr = arrays[attr]
            if len(arr) != n:
                raise SnapshotReadError(
                    f"{f}: field {name!r} has {len(arr)} values, but {raw.path.name} has {n} particles")
            # nParticle = 0 is refused as by the table reader: a parcel of no droplets
            check_values(arr, f, name, positive=attr in ("diameter", "count", "temperature", "density"))
            out[attr] = arr
        check_values(pos, raw.path, raw.path.name)
        return out


_MESH_CACHE: dict = {}


def _cached_mesh(d: Path) -> PolyMesh:
    """PolyMesh.read with a small cache keyed by the mesh files' path, size and mtime
    (a static mesh serves every time of a case; at most two meshes are kept)."""
    key = [str(d.resolve())]
    for name in ("points", "faces", "owner", "neighbour"):
        f = find_foam_file(d, name)
        st = f.stat() if f is not None else None
        key.append((name, st.st_size, st.st_mtime_ns) if st else (name,))
    key = tuple(key)
    mesh = _MESH_CACHE.get(key)
    if mesh is None:
        mesh = PolyMesh.read(d)
        if len(_MESH_CACHE) >= 2:
            _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
        _MESH_CACHE[key] = mesh
    return mesh
