"""Typed configuration: defaults, overlays, dotted overrides, validation with near-miss hints."""

import dataclasses

import pytest
import yaml

from streamer.cli import main
from streamer.config import DEFAULT_CONFIG, Config, ConfigError, all_keys, load_config, to_dict


def test_default_yaml_has_every_key_with_the_schema_default():
    tree = yaml.safe_load(DEFAULT_CONFIG.read_text())
    flat = {f"{s}.{k}": v for s, sec in tree.items() for k, v in sec.items()}
    defaults = Config()
    assert sorted(flat) == sorted(all_keys())
    for key, value in flat.items():
        section, name = key.split(".")
        assert getattr(getattr(defaults, section), name) == value, key


def test_spec_defaults():
    c = load_config()
    assert (c.hands.window, c.hands.threshold, c.segments.min_frames, c.segments.max_frames) == (6, 0.5, 30, 90)
    assert (c.tracking.window, c.tracking.step, c.queries.max_queries, c.queries.keyframe_stride) == (16, 8, 1500, 2)
    # the paper's λ_jerk; its λ_vel = 0.5 holds back fast motion and measured worse (docs/pipeline.md)
    assert (c.filter.lambda_vel, c.filter.lambda_jerk, c.filter.dbscan_eps) == (0.0, 5.0, 0.1)
    assert (c.depth.min, c.depth.max, c.graph.huber_k, c.graph.theta_prior_sigma_deg) == (0.25, 3.0, 1.345, 25.0)


def test_overlay_then_overrides(tmp_path):
    overlay = tmp_path / "mine.yaml"
    overlay.write_text("hands:\n  window: 9\ntracking:\n  step: 4\n")
    c = load_config([overlay], ["hands.window=12", "tracking.backward=false", "filter.static_method=metric"])
    assert (c.hands.window, c.tracking.step, c.tracking.backward, c.filter.static_method) == (12, 4, False, "metric")
    assert isinstance(c.depth.max, float) and load_config(overrides=["depth.max=4"]).depth.max == 4.0


@pytest.mark.parametrize("override, words", [
    ("hands.windoww=3", "unknown config key 'hands.windoww'; did you mean 'hands.window'"),
    ("hand.window=3", "did you mean 'hands.window'"),
    ("hands=3", "unknown config key 'hands'"),
    ("hands.window=six", "hands.window: expected an integer, got 'six'"),
    ("hands.window=2.5", "expected an integer"),
    ("hands.threshold=1.5", "above the maximum 1.0"),
    ("segments.min_frames=0", "below the minimum 1"),
    ("tracking.backend=raft", "'raft' is not one of lk, cotracker3"),
    ("tracking.backward=maybe", "expected true or false"),
    ("depth.min=nan", "NaN"),
    ("hands.window", "expected key=value"),
    ("models.device=gpu", "models.device: 'gpu' is not one of auto, cpu, cuda, cuda:N"),
    ("segments.max_frames=10", "segments.max_frames must be >= segments.min_frames"),
])
def test_bad_overrides(override, words):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    assert words in str(e.value)


def test_bad_config_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("hands:\n  windw: 3\n")
    with pytest.raises(ConfigError, match=rf"{bad}: unknown config key 'hands.windw'; did you mean 'hands.window'"):
        load_config([bad])
    bad.write_text("hands: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config([bad])
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config([tmp_path / "missing.yaml"])


def test_a_shipped_config_by_name_from_any_folder(tmp_path, monkeypatch):
    repo_file = DEFAULT_CONFIG.parent / "motion_blur.yaml"
    monkeypatch.chdir(tmp_path)
    by_path = load_config([repo_file])
    assert by_path != load_config() and load_config(["motion_blur"]) == by_path == load_config(["motion_blur.yaml"])
    (tmp_path / "motion_blur.yaml").write_text("hands:\n  window: 9\n")  # a file where it runs wins
    assert load_config(["motion_blur.yaml"]).hands.window == 9 and load_config(["motion_blur"]) == by_path
    with pytest.raises(ConfigError, match="cannot read config file .*; shipped configs: default, motion_blur"):
        load_config(["motion_blurr"])


def test_cli_exits_2_on_bad_config_before_reading_data(tmp_path, capsys):
    code = main(["run", str(tmp_path / "does-not-exist"), "hands.windoww=3"])
    err = capsys.readouterr().err
    assert code == 2 and "hands.windoww" in err and "hands.window" in err
    assert "does-not-exist" not in err  # the config is validated first
    assert err.count("\n") == 1


def _another_valid_value(value, meta):
    """A value other than `value` that the field's rules accept."""
    if isinstance(value, bool):
        return not value
    if "choices" in meta:
        return next(c for c in meta["choices"] if c != value)
    if "pattern" in meta:
        return next(v for v in ("cpu", "cuda", "cuda:1") if v != value)
    if isinstance(value, str):
        return "elsewhere"
    lo, hi = meta.get("min"), meta.get("max")
    if hi is None or value + 1 <= hi:
        return value + 1
    return value - 1 if isinstance(value, int) else (value + (hi if value < hi else lo)) / 2


def _leaf_fields(cfg):
    for section in dataclasses.fields(cfg):
        for f in dataclasses.fields(getattr(cfg, section.name)):
            yield f"{section.name}.{f.name}", f


def test_every_key_is_a_typed_leaf_that_an_override_sets_alone():
    """The config is sections of typed scalars: each key `all_keys()` lists is `section.name`, takes a
    changed value from the command line, and changes that field and no other."""
    default = to_dict(Config())
    leaves = dict(_leaf_fields(Config()))
    assert sorted(leaves) == sorted(all_keys()) and len(leaves) > 50
    for key, f in leaves.items():
        section, name = key.split(".")
        new = _another_valid_value(default[section][name], f.metadata)
        assert new != default[section][name], key
        got = to_dict(load_config(overrides=[f"{key}={str(new).lower() if isinstance(new, bool) else new}"]))
        assert type(got[section][name]) is type(default[section][name]) and got[section][name] == new, key
        got[section][name] = default[section][name]
        assert got == default, f"{key}=... changed another key"


def test_overrides_may_follow_options(tmp_path, capsys):
    code = main(["run", str(tmp_path / "missing"), "--frames", "3", "hands.windoww=3"])
    assert code == 2 and "did you mean 'hands.window'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["run", str(tmp_path / "missing"), "--bogus"])
    assert e.value.code == 2 and "unrecognized arguments: --bogus" in capsys.readouterr().err
