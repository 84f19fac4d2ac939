"""Hostile input to the render (mitsuspray.engine): a film too large for the memory limit.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mitsuspray.io import read_snapshot, sample_case_path


def test_film_memory_checked_before_rendering(tmp_path, monkeypatch):
    from mitsuspray import engine as render
    from mitsuspray.scene import load_scene, with_overrides

    sc = with_overrides(load_scene(Path(__file__).parents[2] / "scenes" / "small_test.toml"),
                        {"camera.resolution": [16384, 16384]})
    monkeypatch.setattr(render.driver, "prepare", lambda *a, **k: pytest.fail("optics/voxels built first"))
    with pytest.raises(render.RenderError, match=r"16384x16384 pixel film needs about 16384 MiB.*"
                                                  r"grid.memory_limit_MB = 2048"):
        render.render_snapshot(read_snapshot(sample_case_path(), time=0.001), sc)


@pytest.fixture(scope="module")
def small_inputs():
    from mitsuspray import engine as render
    from mitsuspray.scene import load_scene

    cloud = read_snapshot(sample_case_path(), time=0.001)
    return cloud, render.prepare(cloud, load_scene(Path(__file__).parents[2] / "scenes" / "small_test.toml"))


def test_inputs_must_be_prepared_inputs_of_the_cloud_and_stand_alone(small_inputs):
    from mitsuspray import engine as render

    cloud, inp = small_inputs
    kw = dict(spp=1, light_photons=1000, resolution=(16, 16))
    with pytest.raises(TypeError, match="inputs must be a RenderInputs .* got str"):
        render.render_snapshot(cloud, inputs="inputs.npz", **kw)
    with pytest.raises(render.RenderError, match="grid and inputs= were both given"):
        render.render_snapshot(cloud, inputs=inp, grid=inp.grid, **kw)
    with pytest.raises(render.RenderError, match=r"100 parcels\) is not the one inputs= was prepared from"):
        render.render_snapshot(cloud.subset(list(range(100))), inputs=inp, **kw)
    assert render.render_snapshot(cloud, inputs=inp, **kw).image.shape == (16, 16)


def test_samples_beyond_one_mitsuba_call_are_split_into_passes(small_inputs, monkeypatch):
    # Mitsuba crashed the process past 2^31 samples in one call; each call now holds at most
    # MAX_SAMPLES_PER_CALL: with room for two spp, 5 spp run as passes of 2, 2 and 1, the
    # image of passes=3 exactly (same counts, same pass seeds)
    from mitsuspray import engine as render

    cloud, inp = small_inputs
    kw = dict(spp=5, seed=3, max_scattering_order=1, resolution=(16, 16))
    monkeypatch.setattr(render.driver, "MAX_SAMPLES_PER_CALL", 2 * 16 * 16)
    split = render.render_snapshot(cloud, inputs=inp, **kw)
    monkeypatch.undo()
    three = render.render_snapshot(cloud, inputs=inp, passes=3, **kw)
    one = render.render_snapshot(cloud, inputs=inp, **kw)
    assert split.metadata["integrator"]["passes"] == 3
    assert one.metadata["integrator"]["passes"] == 2  # 4 + 1: the multijitter sampler's own split
    np.testing.assert_array_equal(split.image, three.image)
    assert not np.array_equal(split.image, one.image)


def test_a_camera_pass_far_beyond_the_field_of_view_is_refused_before_any_pass(small_inputs, monkeypatch):
    # the pixel size follows the columns: 5000 x 1 px spans 5000 fields of view in height
    from mitsuspray import engine as render
    from mitsuspray.engine import _field_kernels

    cloud, inp = small_inputs
    monkeypatch.setattr(_field_kernels, "trace_source", lambda *a: pytest.fail("photons traced first"))
    monkeypatch.setattr(render.driver, "mitsuba_scene", lambda *a, **k: pytest.fail("Mitsuba pass first"))
    with pytest.raises(render.RenderError, match=r"5000 x 1 px image needs a .* cell camera pass.*check resolution"):
        render.render_snapshot(cloud, inputs=inp, spp=1, light_photons=1000, resolution=(5000, 1))


def test_a_variant_the_machine_cannot_run_is_refused_before_any_work(monkeypatch):
    from mitsuspray import engine as render

    monkeypatch.setattr(render.driver, "prepare", lambda *a, **k: pytest.fail("optics/voxels built first"))
    with pytest.raises(render.RenderSettingsError, match=r"variant must be a Mitsuba variant .* got 'bogus'"):
        render.render_snapshot(None, Path(__file__).parents[2] / "scenes" / "small_test.toml", variant="bogus")


def test_an_unknown_integrator_property_names_integrator_extra(small_inputs):
    from mitsuspray import engine as render

    cloud, inp = small_inputs
    for est in ("field", "hybrid"):  # the hybrid adds its own properties: only the caller's are named
        with pytest.raises(render.RenderError, match=r"integrator_extra \['no_such_property'\]: .*unreferenced"):
            render.render_snapshot(cloud, inputs=inp, spp=1, light_photons=1000, resolution=(16, 16),
                                   estimator=est, integrator_extra={"no_such_property": 1})


def test_the_bands_memory_is_checked_before_the_mitsuba_passes(monkeypatch):
    # 0.05-deg bands (their documented lower bound) on a tight memory limit: refused before the
    # single-scattering pass costs its time
    from mitsuspray import engine as render
    from mitsuspray.medium.grid import GridTooLargeError
    from mitsuspray.scene import load_scene, with_overrides

    sc = with_overrides(load_scene(Path(__file__).parents[2] / "scenes" / "small_test.toml"),
                        {"grid.memory_limit_MB": 400})
    cloud = read_snapshot(sample_case_path(), time=0.001)
    inp = render.prepare(cloud, sc)
    assert render.render_snapshot(cloud, inputs=inp, spp=1, light_photons=1000, resolution=(16, 16)).image.any()
    monkeypatch.setattr(render.driver, "mitsuba_scene", lambda *a, **k: pytest.fail("Mitsuba pass first"))
    with pytest.raises(GridTooLargeError, match=r"last-scattering bands \(3400 bands .*grid.memory_limit_MB = 400"):
        render.render_snapshot(cloud, inputs=inp, spp=1, light_photons=1000, resolution=(16, 16), field_band_deg=0.05)
