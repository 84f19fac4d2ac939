"""Benchmark: prepare + render of the default scene on the bundled sample, this tree vs another.

Times :func:`mitsuspray.engine.prepare` and :func:`mitsuspray.engine.render_snapshot` (64 spp,
the scene's default) on the sample at 0.25, 0.5 and 1 ms, median of ``--repeat`` after one
warm-up (kernel compilation, disk caches), and appends the numbers under ``--tag`` to
validation/results/bench_prepare_render.json. To time an older version of the code, export it
and run this script against it::

    git archive <commit> mitsuspray scenes | tar -x -C /tmp/old
    cp .venv/lib/python3.11/site-packages/mitsuspray/_mie*.so /tmp/old/mitsuspray/
    python validation/bench_prepare_render.py --old-tree /tmp/old --tag before
    PYTHONPATH=. python validation/bench_prepare_render.py --tag current

Run the two alternately (twice each) on a shared machine: only numbers from the same period
compare.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "bench_prepare_render.json"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="current")
    ap.add_argument("--old-tree", default=None, help="import mitsuspray from this folder instead")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    if args.old_tree:  # bypass the editable install's redirecting finder
        sys.meta_path = [f for f in sys.meta_path if "ScikitBuild" not in type(f).__name__]
        sys.path.insert(0, args.old_tree)
    import numpy as np

    import mitsuspray
    from mitsuspray import scene as S
    from mitsuspray import engine as render
    from mitsuspray.io import sample_snapshot

    sc = S.default_scene()
    run = {"package": mitsuspray.__file__, "load_average_1min_at_start": os.getloadavg()[0],
           "snapshots": {}}
    for t in (0.25e-3, 0.5e-3, 1e-3):
        cloud = sample_snapshot(t)
        geom = S.place(sc, cloud)
        render.render_snapshot(cloud, sc, spp=4, seed=0, inputs=render.prepare(cloud, sc, geometry=geom))
        tp, tr = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            inp = render.prepare(cloud, sc, geometry=geom)
            tp.append(time.perf_counter() - t0)
            tr.append(render.render_snapshot(cloud, sc, spp=64, seed=0, inputs=inp).seconds)
        run["snapshots"][f"{t * 1e3:g} ms"] = {"prepare_s": float(np.median(tp)),
                                               "render_s": float(np.median(tr))}
        print(f"[{args.tag}] {t * 1e3:g} ms: prepare {np.median(tp):.3f} s, render {np.median(tr):.3f} s",
              flush=True)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data.setdefault(args.tag, []).append(run)
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(data, indent=2))


if __name__ == "__main__":
    main()
