"""Render settings checked once: RenderSettings / DBISettings from a scene and overrides, the
CLI options that override scene keys (their --help and the JSON they write), and the
refactor check that a render with settings built explicitly equals one with the keywords."""

from __future__ import annotations

import argparse
import json
import tomllib
import warnings

import numpy as np
import pytest

from mitsuspray import cli
from mitsuspray import engine as render
from mitsuspray.cli import options
from mitsuspray.engine import dbi
from mitsuspray.engine.settings import (SCENE_KEYS, DBISettings, RenderSettings,
    RenderSettingsError)
from mitsuspray.io import read_snapshot, sample_case_path
from mitsuspray.scene import load_scene, scene_from_dict, scenes_dir

from test_dbi import _scene as _dbi_scene, _slab  # noqa: E402

SMALL = scenes_dir() / "small_test.toml"

#: A value for every scene-backed setting that differs from the default (written to a TOML).
NON_DEFAULT = {"integrator": {"method": "volpath", "spp": 7, "seed": 4000000000,
                              "max_scattering_order": 5, "roulette_order": 3,
                              "sheet_lobe_fraction": 0.25, "estimator": "camera",
                              "light_photons_per_sample": 0.5, "forward_cone_deg": 20.0,
                              "forward_chain": 3, "field_photons_per_spp": 100,
                              "field_band_deg": 2.0, "field_aim": 0.3, "field_aim_deg": 45.0},
               "camera": {"lens": "pinhole"}}


def _toml_value(v) -> str:
    return f'"{v}"' if isinstance(v, str) else repr(v)


# ---------------------------------------------------------------- defaults are the scene's
def test_defaults_are_the_scene_values_read_independently(tmp_path):
    path = tmp_path / "all_keys.toml"
    text = "".join(f"[{sec}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in keys.items())
                   for sec, keys in NON_DEFAULT.items())
    path.write_text(text)
    raw = tomllib.loads(path.read_text())  # the file as TOML says, not as the scene parser does
    s = RenderSettings.from_scene(load_scene(path))
    assert all(key.rpartition(".")[2] == name for name, key in SCENE_KEYS.items())  # named alike
    assert {k.partition(".")[0] for k in SCENE_KEYS.values()} == set(NON_DEFAULT)
    assert len(SCENE_KEYS) == sum(len(v) for v in NON_DEFAULT.values())  # every one in the file
    for name, key in SCENE_KEYS.items():
        section, _, k = key.partition(".")
        assert getattr(s, name) == raw[section][k], name
    assert s.scene_overrides(load_scene(path)) == {}
    # the keys that are not the scene's keep their "as the scene / automatic" meaning
    assert (s.resolution, s.passes, s.light_photons, s.single_scattering, s.integrator_extra) == \
        (None, None, None, True, {})


def test_small_scene_defaults_and_overrides():
    raw = tomllib.loads(SMALL.read_text())
    sc = load_scene(SMALL)
    s = RenderSettings.from_scene(SMALL)  # a path is read like render_snapshot reads it
    assert (s.spp, s.seed) == (raw["integrator"]["spp"], raw["integrator"]["seed"])
    assert s == RenderSettings.from_scene(sc)
    o = RenderSettings.from_scene(sc, spp=4, seed=None, lens="pinhole")  # None keeps the scene's
    assert (o.spp, o.seed, o.lens) == (4, raw["integrator"]["seed"], "pinhole")
    assert o.scene_overrides(sc) == {"integrator.spp": 4, "camera.lens": "pinhole"}
    assert o.with_overrides(spp=8).spp == 8 and o.spp == 4  # frozen: a new object
    with pytest.raises(AttributeError):
        o.spp = 2
    d = o.to_dict()
    assert json.loads(json.dumps(d)) == d and d["spp"] == 4


def test_the_class_defaults_are_those_of_a_scene_without_the_keys():
    assert RenderSettings() == RenderSettings.from_scene(scene_from_dict({}))


# ----------------------------------------------------------------- bad values name the argument
BAD = [
    ("spp", 0, "an integer >= 1"), ("spp", 2.5, "an integer >= 1"), ("spp", "4", "an integer >= 1"),
    ("spp", True, "an integer >= 1"), ("seed", -1, "[0, 2**32)"), ("seed", 2**32, "[0, 2**32)"),
    ("seed", 1.5, "[0, 2**32)"), ("method", "photon-mapping", "'sheet', 'volpath'"),
    ("max_scattering_order", 0, ">= 1"), ("roulette_order", 0, ">= 1"),
    ("sheet_lobe_fraction", 1.0, "[0, 1)"), ("sheet_lobe_fraction", -0.1, "[0, 1)"),
    ("estimator", "magic", "'field', 'hybrid', 'camera'"), ("light_photons_per_sample", 0, "> 0"),
    ("forward_cone_deg", 90, "(0, 90)"), ("forward_chain", 5, "2, 3, 4 or 'auto'"),
    ("field_photons_per_spp", 0, ">= 1"), ("field_band_deg", 0.0, "[0.05, 10]"),
    ("field_aim", 0.6, "[0, 0.5]"), ("field_aim", -0.1, "[0, 0.5]"), ("field_aim_deg", 0, "(0, 180]"),
    ("field_aim_deg", 181.0, "(0, 180]"),
    ("lens", "fisheye", "'pinhole', 'thin'"), ("resolution", (0, 8), "(rows, cols)"),
    ("resolution", (8,), "(rows, cols)"), ("passes", 0, ">= 1"), ("light_photons", 0.5, ">= 1"),
    ("single_scattering", 1, "True or False"), ("variant", "", "variant"),
    ("integrator_extra", [1], "dict"),
    ("light_photons", 2**40, "<= 68719476736"),
]


@pytest.mark.parametrize("name, value, fragment", BAD)
def test_every_bad_value_names_the_argument(name, value, fragment):
    with pytest.raises(RenderSettingsError, match=rf"^{name} must be ") as exc:
        RenderSettings.from_scene(SMALL, **{name: value})
    assert fragment in str(exc.value) and repr(value) in str(exc.value)
    with pytest.raises(RenderSettingsError, match=rf"^{name} must be "):
        RenderSettings(**{name: value})  # the constructor checks too


@pytest.mark.parametrize("name, value, fragment", BAD[::4])
def test_render_snapshot_refuses_a_bad_keyword_before_any_work(name, value, fragment):
    # cloud=None: reading it, the optics or the voxels would fail differently
    with pytest.raises(render.RenderError, match=rf"^{name} must be "):
        render.render_snapshot(None, SMALL, **{name: value})


def test_unknown_setting_and_wrong_settings_type_are_refused():
    with pytest.raises(RenderSettingsError, match="unknown render setting.*sppp"):
        RenderSettings.from_scene(SMALL, sppp=4)
    with pytest.raises(RenderSettingsError, match="unknown render setting.*sppp"):
        render.render_snapshot(None, SMALL, sppp=4)
    with pytest.raises(TypeError, match="settings must be a RenderSettings"):
        render.render_snapshot(None, SMALL, 16)  # the old positional spp


def test_settings_errors_are_argument_and_render_errors():
    from mitsuspray._checks import ArgumentError

    assert issubclass(RenderSettingsError, render.RenderError)
    assert issubclass(RenderSettingsError, ArgumentError)


# --------------------------------------------------------------------------------- DBI settings
def test_dbi_settings_say_where_the_spp_came_from():
    with_spp, without = _dbi_scene(1.0, spp=8), _dbi_scene(1.0)
    assert DBISettings.from_scene(with_spp) == DBISettings(8, 1, "backlight.spp", "integrator.seed")
    assert DBISettings.from_scene(without) == DBISettings(16, 1, "integrator.spp", "integrator.seed")
    assert DBISettings.from_scene(with_spp, spp=3, seed=9) == DBISettings(3, 9, "argument", "argument")
    for kw, name in ((dict(spp=0), "spp"), (dict(seed=-1), "seed"), (dict(seed=2**32), "seed"),
                     (dict(spp=1.5), "spp")):
        with pytest.raises(RenderSettingsError, match=rf"^{name} must be "):
            DBISettings.from_scene(with_spp, **kw)


def test_dbi_render_with_settings_equals_keywords_and_records_them():
    sc = _dbi_scene(1.0, spp=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the slab is wider than the view on purpose
        cloud = _slab(5e-6, 0.5)
        inp = render.prepare(cloud, sc)
        a = dbi.render_dbi(cloud, inputs=inp, cfd_plv=False)  # [backlight] spp
        b = dbi.render_dbi(cloud, inputs=inp, settings=DBISettings.from_scene(sc), cfd_plv=False)
        c = dbi.render_dbi(cloud, inputs=inp, spp=2, seed=1, cfd_plv=False)
        with pytest.raises(RenderSettingsError, match="^spp must be"):
            dbi.render_dbi(cloud, inputs=inp, spp=0)
        with pytest.raises(dbi.DBIError, match="not both"):
            dbi.render_dbi(cloud, inputs=inp, spp=2, settings=DBISettings.from_scene(sc))
    assert np.array_equal(a.transmission, b.transmission)
    assert a.metadata["settings"] == {"spp": 4, "seed": 1, "spp_from": "backlight.spp",
                                      "seed_from": "integrator.seed"}
    assert c.metadata["spp"] == 2 and c.metadata["settings"]["spp_from"] == "argument"
    assert dbi.dbi_metrics(c)["settings"]["spp_from"] == "argument"


# ------------------------------------------------------------------ CLI: --help says, JSON records
#: The options of each command that override scene keys, and the keys their help must name.
OVERRIDING = {
    "render": {"--spp": ["[integrator] spp"], "--seed": ["[integrator] seed"],
               "--method": ["[integrator] method"],
               "--max-scattering-order": ["[integrator] max_scattering_order"]},
    "validate": {"--spp": ["[integrator] spp", "[backlight] spp"], "--quick-spp": ["[render] quick_spp"],
                 "--seed": ["[integrator] seed"]},
}
OVERRIDING["demo"] = OVERRIDING["compare"] = OVERRIDING["validate"]


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


@pytest.mark.parametrize("command", sorted(OVERRIDING))
def test_help_of_each_overriding_option_names_the_scene_key(command, capsys):
    assert cli.main([command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    actions = {s: a for a in _subparser(command)._actions for s in a.option_strings}
    for opt, keys in OVERRIDING[command].items():
        helptext = " ".join(actions[opt].help.split())
        want = "overrides the scene's " + " and ".join(keys)
        assert want in helptext, (opt, helptext)
        assert " ".join(helptext.split()) in text  # and --help shows it
    # every option standing for a scene key says so (none forgotten)
    for a in _subparser(command)._actions:
        if a.dest in options.SCENE_KEYS and a.option_strings:
            assert "overrides the scene's" in a.help, a.option_strings


def test_batch_has_no_option_that_silently_overrides_a_scene_key():
    for a in _subparser("batch")._actions:
        assert a.dest not in options.SCENE_KEYS, a.option_strings
        if a.dest == "sweep":
            assert "sets a scene key" in a.help


def test_compare_uses_the_shared_count_and_seed_types():
    actions = {a.dest: a for a in _subparser("compare")._actions}
    v = {a.dest: a for a in _subparser("validate")._actions}
    for dest in ("spp", "quick_spp", "seed", "fraction"):
        assert actions[dest].type is v[dest].type, dest
    assert actions["spp"].type is options.count and actions["seed"].type is options.seed


@pytest.mark.parametrize("argv, fragment", [
    (["--spp", "0"], "argument --spp"), (["--quick-spp", "-3"], "argument --quick-spp"),
    (["--seed", "-1"], "argument --seed"), (["--seed", "4294967296"], "argument --seed"),
    (["--fraction", "2"], "argument --fraction"),
])
def test_compare_refuses_bad_counts_and_seeds_as_an_argument(tmp_path, capsys, argv, fragment):
    rc = cli.main(["compare", str(sample_case_path()), "--images", "x/<time>.tif", "--out",
                   str(tmp_path / "c"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and fragment in err
    assert not (tmp_path / "c").exists()


def test_render_sidecar_records_settings_and_the_cli_overrides(tmp_path, capsys):
    out = tmp_path / "r.exr"
    rc = cli.main(["render", str(sample_case_path()), "--time", "0.001", "--scene", str(SMALL),
                   "--out", str(out), "--spp", "4", "--seed", "7", "--no-progress"])
    text, err = capsys.readouterr()
    assert rc == 0, err
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["cli_overrides"] == {"integrator.spp": 4, "integrator.seed": 7}
    assert side["settings_overrides"] == {"integrator.spp": 4, "integrator.seed": 7}
    raw = tomllib.loads(SMALL.read_text())
    assert side["settings"]["spp"] == 4 and side["settings"]["seed"] == 7
    assert side["settings"]["lens"] == "thin" and side["settings"]["method"] == "sheet"
    assert raw["integrator"]["spp"] != 4  # an override indeed
    assert (side["spp"], side["seed"]) == (4, 7)


def test_render_sidecar_without_options_records_no_override(tmp_path, capsys):
    # the scene's own spp, brought down through the scene file (not an option) to stay cheap
    sc = tmp_path / "s.toml"
    sc.write_text(SMALL.read_text().replace("spp = 16", "spp = 4"))
    out = tmp_path / "r.exr"
    rc = cli.main(["render", str(sample_case_path()), "--time", "0.001", "--scene", str(sc),
                   "--out", str(out), "--no-progress", "--max-scattering-order", "1"])
    assert rc == 0, capsys.readouterr().err
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["cli_overrides"] == {"integrator.max_scattering_order": 1}
    assert side["settings"]["spp"] == 4 and side["settings"]["max_scattering_order"] == 1


def test_cli_overrides_helper_puts_an_option_over_a_set_item():
    args = argparse.Namespace(spp=8, quick_spp=None, seed=0)
    got = options.cli_overrides(args, options.PIPELINE_KEYS, {"integrator.spp": 2, "sheet.offset_mm": 1})
    assert got == {"integrator.spp": 8, "backlight.spp": 8, "integrator.seed": 0, "sheet.offset_mm": 1}


# ------------------------------------------------------- refactor check: settings == keywords
@pytest.fixture(scope="module")
def small_inputs():
    sc = load_scene(SMALL)
    cloud = read_snapshot(sample_case_path(), time=0.001)
    return cloud, sc, render.prepare(cloud, sc, acceptance_half_angle_rad=render.lens_half_angle_rad(sc))


@pytest.mark.parametrize("kw", [
    dict(spp=4, seed=3),  # the field estimator (the default)
    dict(spp=5, seed=11, estimator="camera", max_scattering_order=4, roulette_order=2,
         sheet_lobe_fraction=0.2, passes=2, resolution=(32, 32)),
], ids=["field", "camera"])
def test_settings_built_explicitly_render_the_same_image_as_the_keywords(small_inputs, kw):
    cloud, sc, inp = small_inputs
    old = render.render_snapshot(None, inputs=inp, **kw)
    settings = RenderSettings.from_scene(sc, **kw)
    new = render.render_snapshot(None, inputs=inp, settings=settings)
    assert np.array_equal(old.image, new.image)  # bitwise: same seed, same settings
    assert new.settings == settings == old.settings
    assert new.metadata["settings"] == settings.to_dict()
    assert new.metadata["settings_overrides"] == {
        SCENE_KEYS[k]: v for k, v in kw.items() if k in SCENE_KEYS and v != getattr(
            RenderSettings.from_scene(sc), k)}
    # a keyword given with settings replaces that field only
    other = render.render_snapshot(None, inputs=inp, settings=settings, seed=(kw["seed"] + 1))
    assert other.seed == kw["seed"] + 1 and other.spp == kw["spp"]
    assert not np.array_equal(other.image, new.image)



@pytest.mark.parametrize("spp", [(1 << 24) + 1, 4294967297, 10**23])
def test_a_sample_count_past_the_scene_bound_is_refused_before_rendering(spp, tmp_path, capsys):
    """The scene refuses integrator.spp > 2**24; an argument past it was accepted and hung in the
    sample split (1e23) or reached Mitsuba's 32-bit sample count (2**32 + 1)."""
    sc = load_scene(SMALL)
    with pytest.raises(RenderSettingsError, match=r"spp must be an integer >= 1 and <= 16777216"):
        RenderSettings.from_scene(sc, spp=spp)
    with pytest.raises(RenderSettingsError, match="spp must be an integer"):
        DBISettings(spp=spp, seed=0)
    out = tmp_path / "r.exr"
    rc = cli.main(["render", str(sample_case_path()), "--time", "0.0005", "--scene", str(SMALL),
                   "--out", str(out), "--spp", str(spp)])
    assert rc == 2 and "<= 16777216" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_the_field_cone_bound_holds_where_the_field_pass_runs_only():
    # the hybrid is unbiased at any cone, single scattering does not use it; the field keeps the
    # cone's scattering in the camera ray
    from mitsuspray.engine.driver import check_field_cone
    from mitsuspray.scene import with_overrides

    sc = load_scene(SMALL)
    for kw in (dict(estimator="hybrid"), dict(max_scattering_order=1), dict(method="volpath"),
               dict(estimator="field", forward_cone_deg=20.0)):
        check_field_cone(RenderSettings.from_scene(sc, **{"forward_cone_deg": 30.0, **kw}), sc)
    with pytest.raises(RenderSettingsError, match=r"small_test.toml: forward_cone_deg \(integrator.forward_cone_deg\) "
                       r"must be an angle in \(0, 20\] deg with estimator = 'field', got 30"):
        check_field_cone(RenderSettings.from_scene(sc, forward_cone_deg=30.0), sc)
    # a scene's own cone of 30 deg is overridden to the hybrid: accepted
    sc30 = with_overrides(sc, {"integrator.forward_cone_deg": 30.0})
    check_field_cone(RenderSettings.from_scene(sc30, estimator="hybrid"), sc30)
    with pytest.raises(render.RenderError, match="forward_cone_deg"):
        render.render_snapshot(None, SMALL, forward_cone_deg=30.0)  # before any work (cloud=None)


def test_the_aimed_cone_must_lie_beyond_the_forward_cone_where_the_field_runs():
    from mitsuspray.engine.driver import check_field_cone

    sc = load_scene(SMALL)
    for kw in (dict(estimator="hybrid"), dict(field_aim=0.0), dict(field_aim_deg=15.1)):
        check_field_cone(RenderSettings.from_scene(sc, **{"forward_cone_deg": 15.0, "field_aim_deg": 12.0, **kw}), sc)
    with pytest.raises(RenderSettingsError, match=r"small_test.toml: field_aim_deg \(integrator.field_aim_deg\) "
                       r"must exceed forward_cone_deg = 15 deg where field_aim > 0, got 15.0"):
        check_field_cone(RenderSettings.from_scene(sc, forward_cone_deg=15.0, field_aim_deg=15.0), sc)
    with pytest.raises(render.RenderError, match="field_aim_deg"):
        render.render_snapshot(None, SMALL, field_aim_deg=5.0)  # before any work (cloud=None)


def test_too_many_light_pass_photons_are_refused_before_any_work():
    # 2^20 spp x 2^17 photons per spp = 2^37 photons, each factor inside its own range
    with pytest.raises(RenderSettingsError, match=r"would trace 1.37e\+11 photons .*field_photons_per_spp"):
        render.render_snapshot(None, SMALL, spp=2**20, field_photons_per_spp=2**17)
    with pytest.raises(RenderSettingsError, match=r"light_photons_per_sample x pixels"):
        render.render_snapshot(None, SMALL, spp=2**24, estimator="hybrid", light_photons_per_sample=100.0)
