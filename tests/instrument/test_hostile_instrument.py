"""Hostile conditions for the camera frames (mitsuspray.instrument): a render killed while it
wrote its frames.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np


def test_frames_temporary_of_a_killed_render_is_removed_by_the_next_run(tmp_path):
    # A SIGKILL during `render --frames` left a hidden .<dir>.<pid>.<hex>.tmp folder (38 MB)
    # beside the frames folder that later runs never removed.
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from mitsuspray import scene as S
        from mitsuspray import engine as render
        from mitsuspray.instrument import sensor as Z
        sc = S.load_scene(S.scenes_dir() / "small_test.toml")
        geom = S.place(sc, None, origin=(0, 0, 0), axis=(0, -1, 0))
        img = np.zeros(geom.image_shape)
        img[10:30, 30:34] = 5e-4
        res = render.RenderResult(image=img, seconds=0, spp=1, seed=0,
                                  metadata={{"snapshot": {{"time_s": 0.0005}}}}, geometry=geom)
        real = Z.write_tiff_frames
        def slow(path, *a, **k):
            real(path, *a, **k)
            print("wrote", path, flush=True)
            time.sleep(120)  # killed here, with frame_0000.tif in the temporary folder
        Z.write_tiff_frames = slow
        Z.write_camera_frames(res, sc, {str(tmp_path / "shot_frames")!r}, 3)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("wrote"), line + proc.stdout.read()[-2000:]
    finally:
        proc.kill()
        proc.wait()
    (stale,) = [p for p in tmp_path.iterdir() if p.name.startswith(".shot_frames.")]
    assert stale.name == f".shot_frames.{proc.pid}.{stale.name.split('.')[-2]}.tmp"
    assert (stale / "frame_0000.tif").is_file()
    running = tmp_path / f".shot_frames.{os.getpid()}.0123abcd.tmp"  # a run still writing
    running.mkdir()
    other = tmp_path / f".other_frames.{proc.pid}.0123abcd.tmp"  # not this folder's
    other.mkdir()

    from mitsuspray import engine as render
    from mitsuspray.instrument import sensor
    from mitsuspray import scene as S

    sc = S.load_scene(S.scenes_dir() / "small_test.toml")
    geom = S.place(sc, None, origin=(0, 0, 0), axis=(0, -1, 0))
    img = np.zeros(geom.image_shape)
    img[10:30, 30:34] = 5e-4
    res = render.RenderResult(image=img, seconds=0, spp=1, seed=0,
                              metadata={"snapshot": {"time_s": 0.0005}}, geometry=geom)
    sensor.write_camera_frames(res, sc, tmp_path / "shot_frames", 2)
    assert not stale.exists()
    assert running.is_dir() and other.is_dir()
    assert sorted(p.name for p in (tmp_path / "shot_frames").glob("frame_*.tif")) == [
        "frame_0000.tif", "frame_0001.tif"]
