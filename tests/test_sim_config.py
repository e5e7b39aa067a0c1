"""Tests of sim.config: defaults, validation messages, YAML loading."""

from __future__ import annotations

import pathlib

import pytest

from sim.config import SimConfig, SimConfigError, load_sim_config

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"


def test_defaults():
    cfg = SimConfig.default()
    assert cfg.model == "throttle"
    assert cfg.task_period_s == 0.01 and cfg.ticks_per_task == 10
    assert cfg.speed == 20.0 and cfg.seed_key is False
    assert cfg.gain_calibration == "loop_gain"
    assert SimConfig.from_mapping(None) == cfg
    assert SimConfig.from_mapping({"sim": None}) == cfg


def test_nested_and_wrapped_mapping():
    cfg = SimConfig.from_mapping(
        {"sim": {"model": "loop", "loop": {"num": [2, 1], "den": [1, 3, 0], "delay_s": 0.1},
                 "noise": {"hw": 0.0}, "nonlinear": {"enabled": False}, "seed": 7,
                 "calibration": {"loop_gain": 2}}}
    )
    assert cfg.loop.num == (2.0, 1.0) and cfg.loop.delay_s == 0.1
    assert cfg.noise.hw == 0.0 and cfg.noise.ch == SimConfig().noise.ch
    assert cfg.nonlinear.enabled is False and cfg.seed == 7
    assert cfg.calibration == {"loop_gain": 2.0}


@pytest.mark.parametrize(
    ("mapping", "key", "text"),
    [
        ({"modle": "loop"}, "modle", "did you mean 'model'"),
        ({"model": "pendulum"}, "model", "throttle, loop"),
        ({"noise": {"hw": -1}}, "noise.hw", ">= 0"),
        ({"noise": {"chh": 0.1}}, "noise.chh", "did you mean 'ch'"),
        ({"noise": {"hw": "loud"}}, "noise.hw", "expected a number"),
        ({"nonlinear": {"enabled": "yes"}}, "nonlinear.enabled", "true or false"),
        ({"seed": 1.5}, "seed", "integer"),
        ({"seed_key": 1}, "seed_key", "true or false"),
        ({"task_period_s": 0.0105}, "task_period_s", "1 ms"),
        ({"task_period_s": 0}, "task_period_s", "> 0"),
        ({"loop": {"num": [1, "x"]}}, "loop.num[1]", "expected a number"),
        ({"loop": {"num": [1, 0], "den": [1, 1]}}, "loop.num", "strictly proper"),
        ({"loop": {"den": [0, 0]}}, "loop.den", "nonzero"),
        ({"loop": {"delay_s": float("nan")}}, "loop.delay_s", "finite"),
        ({"throttle": {"substeps": 0}}, "throttle.substeps", "1..50"),
        ({"throttle": {"intake_time_constnt_s": 0.1}}, "throttle.intake_time_constnt_s", "intake_time_constant_s"),
        ({"gain_calibration": "1bad"}, "gain_calibration", "identifier"),
        ({"loop": {"delay_s": 20}}, "loop.delay_s", "<= 10"),
        ({"throttle": {"air_leak_pct": 30}}, "throttle.air_leak_pct", "below throttle_op_pct"),
        ({"throttle": {"throttle_op_pct": 120}}, "throttle.throttle_op_pct", "< 100"),
        ({"calibration": {"x": "high"}}, "calibration.x", "expected a number"),
        ({"noise": [1, 2]}, "noise", "mapping"),
    ],
)
def test_validation_errors(mapping, key, text):
    with pytest.raises(SimConfigError) as info:
        SimConfig.from_mapping(mapping)
    assert info.value.key == key
    assert text in str(info.value)
    assert str(info.value).startswith(key)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ["sim-throttle.yaml", "sim-loop.yaml"])
def test_shipped_configs_load(name):
    cfg = load_sim_config(CONFIGS / name)
    assert cfg.model == name.removeprefix("sim-").removesuffix(".yaml")


def test_shipped_throttle_config_is_the_default():
    assert load_sim_config(CONFIGS / "sim-throttle.yaml") == SimConfig.default()


@pytest.mark.parametrize(
    ("text", "line", "key"),
    [
        ("sim:\n  model: throttle\n  noise:\n    hw: 0.02\n    chh: 0.1\n", 5, "noise.chh"),
        ("model: loop\nloop:\n  num:\n    - 1.0\n    - oops\n", 5, "loop.num[1]"),
        ("sim:\n  speed: -3\n", 2, "speed"),
    ],
)
def test_yaml_errors_name_file_line_and_key(tmp_path, text, line, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SimConfigError) as info:
        load_sim_config(path)
    assert info.value.line == line and info.value.key == key
    assert str(info.value).startswith(f"{path}:{line}: {key}: ")


def test_yaml_syntax_error_and_missing_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("sim:\n  model: [loop\n")
    with pytest.raises(SimConfigError) as info:
        load_sim_config(path)
    assert info.value.file == str(path) and info.value.line is not None
    with pytest.raises(SimConfigError, match="cannot read"):
        load_sim_config(tmp_path / "missing.yaml")
