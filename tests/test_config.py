"""The config loader: base.yaml mirrors the dataclasses, inheritance, unknown keys, coercion, checks."""

from __future__ import annotations

import dataclasses

import pytest

from gtsam_mamd.config import CONFIG_DIR, Config, DepthNoise, apply_overrides, load_config, prior_overrides
from gtsam_mamd.errors import ConfigError


def _write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_base_yaml_mirrors_the_dataclass_defaults():
    assert load_config() == Config()
    assert load_config(CONFIG_DIR / "base.yaml") == Config()


def test_calib_yaml_inherits_base_and_changes_only_its_keys():
    cfg = load_config(calib=True)
    assert cfg.use_calib and cfg.dataset.subsample == 2
    assert dataclasses.replace(cfg, use_calib=False, dataset=Config().dataset) == Config()


def test_inherit_cycle_is_an_error(tmp_path):
    _write(tmp_path, "a.yaml", "inherit: b.yaml\n")
    _write(tmp_path, "b.yaml", "inherit: a.yaml\n")
    with pytest.raises(ConfigError, match="circular 'inherit'"):
        load_config(tmp_path / "a.yaml")


def test_missing_parent_names_it(tmp_path):
    with pytest.raises(ConfigError, match="config file not found: .*nowhere.yaml"):
        load_config(_write(tmp_path, "a.yaml", "inherit: nowhere.yaml\n"))


@pytest.mark.parametrize("text, message", [
    ("trackng:\n  huber: 2\n", r"a.yaml: unknown key 'trackng'"),
    ("tracking:\n  hubber: 2\n", r"a.yaml.tracking: unknown key 'hubber'"),
    ("prior:\n  rgbd:\n    noise:\n      z: 1\n", r"a.yaml.prior.rgbd.noise: unknown key 'z'"),
    ("tracking: 3\n", r"a.yaml.tracking: expected a mapping"),
    ("- 1\n", "the top level must be a mapping"),
    ("tracking: [\n", "not valid YAML"),
])
def test_bad_files_name_the_file_and_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_config(_write(tmp_path, "a.yaml", text))


@pytest.mark.parametrize("override, message", [
    ("tracking.max_iters=2.5", "expected an integer"),
    ("tracking.huber=abc", "expected a number"),
    ("reloc.strict=1", "expected true or false"),
    ("tracking.filtering_mode=median", "expected one of weighted_pointmap"),
    ("prior.name=dust3r", "expected one of mast3r, rgbd, simulated"),
    ("prior.rgbd.dense.iterations=5", "expected a list"),
    ("prior.rgbd.noise.C_edge=3.5", r"prior.rgbd.noise: rgbd depth noise: need 1 <= C_edge < C_floor"),
    ("tracking", "must look like section.key=value"),
])
def test_bad_overrides_are_errors(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[override])


def test_values_are_coerced_to_the_field_types():
    cfg = load_config(overrides=["tracking.max_iters=7.0", "tracking.huber=2", "prior.rgbd.dense.iterations=[3, 2]",
                                 "dataset.max_frames=null", "prior.precision=fp16"])
    assert cfg.tracking.max_iters == 7 and isinstance(cfg.tracking.max_iters, int)
    assert cfg.tracking.huber == 2.0 and isinstance(cfg.tracking.huber, float)
    assert cfg.prior.rgbd.dense.iterations == (3, 2) and cfg.dataset.max_frames is None
    assert cfg.prior.precision == "fp16"


def test_overrides_leave_the_input_config_alone():
    base = Config()
    changed = apply_overrides(base, ["prior.rgbd.noise.a=0.002", "retrieval.index.shortlist=8"])
    assert changed.prior.rgbd.noise.a == 0.002 and changed.retrieval.index.shortlist == 8
    assert base == Config()


def test_from_dict_round_trips_and_checks():
    cfg = load_config(calib=True, overrides=["prior.name=rgbd", "prior.rgbd.dense.iterations=[4]"])
    assert Config.from_dict(cfg.to_dict()) == cfg
    assert Config.from_dict({"tracking": {"huber": 3}}).tracking.huber == 3.0
    with pytest.raises(ConfigError, match=r"manifest\.json: config.tracking: unknown key 'x'"):
        Config.from_dict({"tracking": {"x": 1}}, where="manifest.json: config")


def test_retired_keys_are_dropped_from_recorded_configs_and_refused_elsewhere():
    old = Config().to_dict()
    old["dataset"]["img_downsample"] = 1
    assert Config.from_dict(old, recorded=True) == Config()
    with pytest.raises(ConfigError, match=r"'dataset.img_downsample' was removed .*delete it"):
        Config.from_dict(old)
    with pytest.raises(ConfigError, match=r"override 'dataset.img_downsample=2'.*'dataset.img_downsample' was removed"):
        apply_overrides(Config(), ["dataset.img_downsample=2"])
    with pytest.raises(ConfigError, match=r"unknown key 'img_downsample'"):  # retired only where it was
        Config.from_dict({"tracking": {"img_downsample": 1}}, recorded=True)


def test_prior_flags_become_overrides_with_any_path():
    flags = prior_overrides("mast3r", checkpoint="/ckpt/a: b.pth", device="cuda:1", seed=3)
    cfg = load_config(overrides=flags)
    assert (cfg.prior.name, cfg.prior.checkpoint, cfg.prior.device, cfg.prior.seed) == \
        ("mast3r", "/ckpt/a: b.pth", "cuda:1", 3)
    assert prior_overrides() == ()


def test_depth_noise_is_checked_against_the_match_threshold():
    DepthNoise().check(1.5)
    with pytest.raises(ConfigError, match="tracking.Q_conf"):
        DepthNoise().check(3.5, "tracking.Q_conf")
    with pytest.raises(ConfigError, match=r"Q_edge \* C_max < Q_conf\^2"):
        DepthNoise(Q_edge=1.0).check(1.5)
