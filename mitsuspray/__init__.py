"""mitsuspray: turn Lagrangian spray CFD snapshots into the Mie-scattering image a camera records.

Stages (each a small package with plain data in and out; docs/architecture.md):
``io`` (read) -> ``parcels.ParcelCloud`` -> ``scene`` (placed) -> ``optics`` / ``medium``
-> ``models`` (``engine`` renders) -> ``analysis``, run per snapshot by ``pipeline`` and over
cases by ``report``, ``compare`` and ``batch``; ``optics.mie`` holds the native Mie core.
Importing this package imports neither Mitsuba nor Dr.Jit.

Units are SI unless a name or docstring says otherwise (``_m``, ``_mm``, ``_um``, ``_deg``,
``_s`` suffixes); radiance is W m^-2 sr^-1.

References
----------
The method this package reproduces and tests is that of

.. [Wang] S. Wang, J. Cao, S. Yang, X. Li, D. L. S. Hung and M. Xu, "Post Processing Method
   for Lagrangian Spray Field Based on Mie Scattering Theory", School of Mechanical
   Engineering and University of Michigan-Shanghai Jiao Tong University Joint Institute,
   Shanghai Jiao Tong University. The manuscript the project works from names no venue or
   year of publication; its reference list cites a web page accessed on 28 Feb 2021.

Throughout the code, "the paper" means this reference [Wang] (so does "Wang et al." without
a year or journal; other authors named Wang are cited with theirs), and an equation, figure or
table number given without another source ("eq. 12" or "eq. (12)", "Fig. 1", "Table 1") is
the paper's. Other sources are cited in full in the docstring that uses them;
``docs/references.md`` lists them all.
"""


from mitsuspray._version import __version__  # noqa: E402
from mitsuspray.parcels import ParcelCloud, ParcelDataError  # noqa: E402

__all__ = ["ParcelCloud", "ParcelDataError", "__version__"]
