"""ECN PLV penetrations and image shapes on the bundled sample, as JSON (argv[1]).

Run on two commits and diff the files: validation/results/plv_bounded_grid.md.
"""
import json, sys
from mitsuspray.io import read_case, sample_case_path, sample_dir
from mitsuspray.analysis.cfd import projected_liquid_volume, summary
out = {}
for name in [str(sample_case_path()), str(sample_dir()/"sprayCloud_0.001.csv")]:
    kw = {}
    if name.endswith(".csv"):
        case = read_case(name)
        c0 = read_case(sample_case_path()).snapshot(0.001)
        clouds = [case.snapshot(None)]
        kw = dict(origin=c0.origin, axis=c0.axis)
    else:
        clouds = list(read_case(name))
    for cl in clouds:
        r = projected_liquid_volume(cl, **kw)
        out[f"{name}@{cl.time}"] = [r.penetration_m, list(r.image.shape)]
        if not name.endswith(".csv"):
            out[f"{name}@{cl.time}:summary"] = {k: v for k, v in summary(cl).items() if "plv" in k}
json.dump(out, open(sys.argv[1], "w"), indent=1, default=str)
