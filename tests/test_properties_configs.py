"""Property tests: DQNConfig values (built directly, from a dict, from a JSON file), grid TOML files and
schedule JSON files, generated field by field from the dataclasses' own fields (no list of bad values)."""

import dataclasses
import json
import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from properties import any_float, anything, check_refusal, json_anything, outcome

from lmag_core.agents.dqn import DQNConfig
from lmag_core.env.rewards import PRESETS
from lmag_core.errors import ConfigError, LmagError
from lmag_core.grid.spec import CELL_KEYS, CONFIG_KEYS, load_grid
from lmag_core.policies.schedule import Schedule, load_schedule

FIELDS = [f.name for f in dataclasses.fields(DQNConfig)]
DEFAULTS = DQNConfig().to_dict()


def near(value):
    """Values near a field's default: of its own type, of the neighbouring ones, and of any other type."""
    if isinstance(value, bool):
        return st.one_of(st.booleans(), anything)
    if isinstance(value, int):
        return st.one_of(st.integers(-3, 10 * max(1, value)), any_float, anything)
    if isinstance(value, float):
        return st.one_of(any_float, st.floats(-2, 2), st.integers(-3, 3), anything)
    if isinstance(value, str):
        return st.one_of(st.text(max_size=8), anything,
                         st.sampled_from(list(PRESETS)) if value in PRESETS else st.just(value))
    if isinstance(value, list | tuple):
        return st.one_of(st.lists(st.integers(-2, 300), max_size=4), anything)
    return anything


# a few fields at a time, each near its default or anything
changes = st.lists(st.sampled_from(FIELDS), min_size=1, max_size=3, unique=True).flatmap(
    lambda names: st.fixed_dictionaries({n: near(DEFAULTS.get(n)) for n in names}))


def json_ok(data) -> bool:
    try:
        json.dumps(data, allow_nan=True)
    except (TypeError, ValueError):
        return False
    return True


def check_config(config: DQNConfig) -> None:
    """A config that was accepted: its numbers finite, and it round-trips through JSON unchanged."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, float):
            assert math.isfinite(value), f"{f.name}={value}"
    assert DQNConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


@settings(max_examples=150)
@given(values=changes)
def test_dqnconfig_values_are_taken_or_refused_by_field(values):
    for build in (lambda: DQNConfig(**values), lambda: DQNConfig.from_dict(values),
                  lambda: DQNConfig().replace(**values)):
        config = outcome(build, *values.values(), about=tuple(values))
        if config is not None:
            check_config(config)
            for name, value in values.items():  # taken as given, never replaced by a default
                if name not in ("lm", "format_version") and not isinstance(value, list):
                    assert getattr(config, name) == value, name


@settings(max_examples=60)
@given(data=st.one_of(json_anything, changes.filter(lambda d: json_ok(d)), st.dictionaries(st.text(max_size=6), json_anything, max_size=3)),
       raw=st.one_of(st.none(), st.text(max_size=40), st.binary(max_size=20)))
def test_dqnconfig_json_files_load_or_name_the_file(tmp_path_factory, data, raw):
    path = tmp_path_factory.mktemp("config") / "config.json"
    if raw is None:
        path.write_text(json.dumps(data, allow_nan=True))
    else:
        path.write_bytes(raw.encode() if isinstance(raw, str) else raw)
    config = outcome(lambda: DQNConfig.from_json(path), str(path))
    if config is not None:
        check_config(config)


# -- grid TOML files --------------------------------------------------------------------------------------------
def toml_value(value) -> str:
    """``value`` written as TOML (strings JSON-quoted, inline tables), or an invalid token now and then."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value if v is not None) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items() if v is not None) + "}"
    return json.dumps(str(value))


keys = st.one_of(st.sampled_from(sorted(CONFIG_KEYS | set(CELL_KEYS) | {"seed"})), st.text("abcxyz_", min_size=1, max_size=6))
table = st.dictionaries(keys, st.one_of(anything, any_float, st.sampled_from(list(PRESETS))), max_size=4)


@settings(max_examples=60)
@given(description=st.one_of(st.text(max_size=10), st.integers()), seeds=st.one_of(st.lists(st.integers(-2, 5), max_size=3), anything),
       training=table, axes=st.dictionaries(keys, st.one_of(st.lists(anything, max_size=3), table), max_size=2),
       junk=st.one_of(st.just(""), st.text(max_size=20)))
@example(description="d", seeds=[0, 1], training={"minutes": 1.0, "agent": "mlp", "gamma": 0.9},
         axes={"reward": ["RF1", "RF5"]}, junk="")
def test_grid_files_load_or_are_refused_naming_the_file(tmp_path_factory, description, seeds, training, axes, junk):
    lines = [f"description = {toml_value(description)}", f"seeds = {toml_value(seeds)}", "[training]"]
    lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in training.items() if v is not None]
    lines += ["[axes]"] + [f"{json.dumps(k)} = {toml_value(v)}" for k, v in axes.items()] + [junk]
    path = tmp_path_factory.mktemp("grid") / "g.toml"
    path.write_text("\n".join(lines))
    grid = outcome(lambda: load_grid(path), str(path))
    if grid is not None:
        assert grid.cells and all(c.minutes is None or (c.minutes > 0 and math.isfinite(c.minutes))
                                      for c in grid.cells)
        for cell in grid.cells:
            check_config(cell.config)


# -- schedule JSON files -----------------------------------------------------------------------------------------
events = st.lists(st.one_of(st.fixed_dictionaries({"dap": st.one_of(st.integers(-5, 400), anything)},
                                                  optional={"n_kg_ha": st.one_of(st.sampled_from([0.0, 40.0, 80.0]), any_float, anything),
                                                            "irrigation_mm": st.one_of(st.sampled_from([6.0, 12.0]), any_float)}),
                            anything), max_size=4)
schedules = st.fixed_dictionaries(
    {}, optional={"site": st.one_of(st.sampled_from(["florida", "florida-1982"]), anything),
                  "reward": st.one_of(st.sampled_from(list(PRESETS)), anything, st.text(",.0123456789nainf", max_size=12)),
                  "events": st.one_of(events, anything), "weather": st.one_of(st.sampled_from(["fixed", "generated"]), anything),
                  "weather_seed": anything})


@settings(max_examples=80)
@given(data=st.one_of(schedules.filter(lambda d: json_ok(d)), json_anything))
@example(data={"site": "florida", "reward": "0.2,1,1,5", "events": [{"dap": 10, "n_kg_ha": 40.0}]})
def test_schedule_json_files_load_or_are_refused(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("schedule") / "s.json"
    path.write_text(json.dumps(data, allow_nan=True))
    try:
        schedule = load_schedule(path)
    except LmagError as err:
        check_refusal(err, str(path))
        return
    assert isinstance(schedule, Schedule)
    assert all(math.isfinite(e.n_kg_ha) and math.isfinite(e.irrigation_mm) for e in schedule.events)
    assert Schedule.from_dict(json.loads(json.dumps(schedule.to_dict()))) == schedule


def test_a_refused_config_value_names_the_field():
    try:
        DQNConfig(gamma=float("nan"))
    except ConfigError as err:
        check_refusal(err, "gamma")
    else:
        raise AssertionError("gamma=nan was accepted")


# -- the training guard: weights whose returns cannot be learnt finite are refused at config time --------------
@settings(max_examples=100)
@given(weights=st.one_of(st.lists(any_float, min_size=3, max_size=4).map(lambda ws: ",".join(map(repr, ws))),
                         st.sampled_from(list(PRESETS))),
       scale=st.one_of(any_float, st.floats(1e-6, 1e20)))
def test_training_weights_and_scale_give_finite_learnable_returns_or_are_refused(weights, scale):
    from lmag_core.env.rewards import TRAINABLE_RETURN, as_weights

    config = outcome(lambda: DQNConfig(agent="mlp", site="florida", reward=weights, reward_scale=scale), weights, scale,
                     about=("reward", "reward_scale"))
    if config is not None:
        w = as_weights(config.reward)
        # the largest season any reward term allows, scaled, and its square (the TD loss) stay finite in float32
        worst = w.reward(1e5, 0, 0, 0) * config.reward_scale
        assert math.isfinite(worst) and worst <= TRAINABLE_RETURN and float(np.float32(worst) ** 2) < float("inf")


def test_lmag_train_refuses_unlearnable_weights_before_writing_anything(tmp_path, capsys):
    from lmag_core.cli import main

    out = tmp_path / "run"
    for flags in (["--weights", "0.2,1,nan"], ["--reward", "RF1", "--set", "reward_scale=1e12"]):
        try:
            code = main(["train", "--agent", "mlp", "--site", "florida", *flags, "--out", str(out)])
        except SystemExit as exit:  # argparse's usage error
            code = exit.code
        assert code == 2
        message = capsys.readouterr().err.strip()
        assert message.count("\n") == 0 and ("w3=nan" in message or "reward_scale=1000000000000.0" in message), message
        assert not out.exists()
