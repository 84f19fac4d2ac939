"""Peak resident memory of a render versus film size and samples per pixel.

Backs ``mitsuspray.engine.FILM_BYTES_PER_PIXEL`` (the film pre-check): renders the bundled
sample at 1 ms with ``scenes/small_test.toml`` at several resolutions and spp, one pass, each
in a fresh process, and reports the growth of the peak resident set over the state after
``prepare`` (optics and voxels built), per pixel.

    python validation/bench_render_memory.py    # -> validation/results/render_memory.md
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ONE = """
import json, resource, sys
from mitsuspray.io import sample_snapshot
from mitsuspray.scene import load_scene
from mitsuspray import engine as render
cloud = sample_snapshot(0.001)
sc = load_scene(sys.argv[3])
inp = render.prepare(cloud, sc)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
spp, res = int(sys.argv[1]), int(sys.argv[2])
render.render_snapshot(cloud, sc, spp=spp, inputs=inp, resolution=(res, res), passes=1)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"spp": spp, "pixels": res * res, "growth_MiB": (after - before) / 1024}))
"""

CASES = [(1, 400), (16, 400), (64, 400), (1, 1000), (4, 2000)]


def main() -> None:
    root = Path(__file__).resolve().parents[1]
    scene = root / "scenes" / "small_test.toml"
    rows = []
    for spp, res in CASES:
        out = subprocess.run([sys.executable, "-c", ONE, str(spp), str(res), str(scene)],
                             capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    base = rows[0]
    lines = ["# Render memory versus film size (bench_render_memory.py)", "",
             "Peak resident-set growth during `render_snapshot` (one pass) over the state after "
             "`prepare`; bundled sample at 1 ms, `scenes/small_test.toml`, LLVM variant.", "",
             "| spp | pixels | growth MiB | marginal B/pixel vs 400x400, 1 spp |", "|---|---|---|---|"]
    for r in rows:
        dp = r["pixels"] - base["pixels"]
        marg = (r["growth_MiB"] - base["growth_MiB"]) * 2**20 / dp if dp else float("nan")
        lines.append(f"| {r['spp']} | {r['pixels']} | {r['growth_MiB']:.1f} | {marg:.1f} |")
    out = root / "validation" / "results" / "render_memory.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
