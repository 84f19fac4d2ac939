"""OpenFOAM Lagrangian clouds: ``<case>/<time>/lagrangian/<cloud>/``.

Reads what OpenFOAM's ``Cloud<...>::write`` produces (OpenFOAM.com v1706+ such as
v1912, OpenFOAM.org v5+, and pre-v5 versions):

* field files (``d``, ``nParticle``, ``U``, ``T``, ``rho`` ...) as ``IOField``: a FoamFile
  header then ``N ( ... )``. ASCII (one value per line, vectors as ``(x y z)``), the compact
  uniform form ``N{value}`` that v1912 writes for uniform fields, and binary
  (``format binary;``: raw little/big-endian values of the width stated by
  ``arch "LSB;label=32;scalar=64"`` between ``N(`` and ``)``); any file may be gzip
  compressed (``d.gz``).
* positions: ``positions`` / ``coordinates`` of class ``Cloud<...>``:

  - Cartesian ``(x y z) celli`` (OpenFOAM.com ``writeLagrangianPositions``),
    pre-v5 ``(x y z) celli tetFacei tetPti``;
  - barycentric ``(a b c d) celli tetFacei tetPti`` (OpenFOAM.com ``coordinates``,
    OpenFOAM.org v5+ ``positions``), converted to Cartesian exactly as OpenFOAM's
    ``particle::position()`` does for a static mesh: the tet is
    (cell centre, face base point, face point, next face point) of ``tetIndices::tet``,
    with the base point chosen by ``polyMeshTetDecomposition::findFaceBasePts``
    and cell centres from ``primitiveMesh::makeCellCentresAndVols``.
    In binary each record is ``(`` + raw struct + ``)`` + newline
    (``IOPosition::writeData`` and ``OSstream::write(const char*, streamsize)``).

* decomposed cases (``processor*/<time>/lagrangian/<cloud>``; each processor's own mesh).
* the injector position and direction from ``constant/<cloud>Properties``
  (``injectionModels { ... position (x y z); direction (x y z); }`` or
  ``positionAxis ((pos dir))``).

Nothing here writes into the case directory. The modules, in reading order:
:mod:`~mitsuspray.io.openfoam.numparse` (number lists), :mod:`~mitsuspray.io.openfoam.foamfile`
(headers, lists, fields, positions), :mod:`~mitsuspray.io.openfoam.mesh` (polyMesh,
barycentric coordinates), :mod:`~mitsuspray.io.openfoam.injector` and
:mod:`~mitsuspray.io.openfoam.case` (case layout, :class:`OpenFOAMCase`);
:mod:`~mitsuspray.io.openfoam.reader` registers the reader.
"""

from __future__ import annotations

from mitsuspray.io.openfoam.case import OpenFOAMCase, is_openfoam_case, locate_case_root
from mitsuspray.io.openfoam.foamfile import (FoamFile, RawPositions, find_foam_file, read_field, read_foam_file,
                                             read_positions)
from mitsuspray.io.openfoam.injector import read_cloud_output_properties, read_injector
from mitsuspray.io.openfoam.mesh import PolyMesh
from mitsuspray.io.openfoam.numparse import get_fast_kernel, parse_numbers
from mitsuspray.io.openfoam import reader  # noqa: F401  (registers the "openfoam" reader)

__all__ = ["OpenFOAMCase", "is_openfoam_case", "locate_case_root", "FoamFile", "RawPositions",
           "find_foam_file", "read_field", "read_foam_file", "read_positions", "read_injector",
           "read_cloud_output_properties", "PolyMesh", "get_fast_kernel", "parse_numbers"]
