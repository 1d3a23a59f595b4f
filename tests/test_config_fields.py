"""Every config field earns its place: a recipe sets it, a product grid sets it, or it is a documented user
knob; an option no longer offered loads from a stored config only at its old default.

The product grids are the grids lmag ships (``lmag_core/grid/grids/``: the paper's tables and ablations, and
the test grid); the research record's grids (``experiments/recipe_search/``) are frozen with the values they ran.
"""

import dataclasses
import json
import tomllib

import pytest

from lmag_core.agents import lm_qnetwork
from lmag_core.agents.dqn import USER_KNOBS, DQNConfig
from lmag_core.agents.lm_qnetwork import LMQNetworkConfig
from lmag_core.agents.policy import make_agent
from lmag_core.agents.recipes import RECIPES
from lmag_core.errors import ConfigError
from lmag_core.grid.spec import SHIPPED_GRIDS
from lmag_core.policies import shipped

PRODUCT_GRIDS = sorted(p.stem for p in SHIPPED_GRIDS.glob("*.toml"))
GRID_ONLY_KEYS = {"minutes", "num_cpus"}  # a cell's budget and Ray CPUs: not config fields


def _keys(values: dict, prefix: str = "") -> set[str]:
    """The field names a dict of config values sets ('lm' and 'lm.pooling' for a nested lm table)."""
    out = set()
    for key, value in values.items():
        out |= {prefix + key, *(_keys(value, f"{prefix}{key}.") if key == "lm" and isinstance(value, dict) else ())}
    return out


def recipe_keys() -> set[str]:
    return {k for recipe in RECIPES.values() for part in recipe.values() for k in _keys(part)}


def grid_keys() -> set[str]:
    keys = set()
    for name in PRODUCT_GRIDS:
        grid = tomllib.loads((SHIPPED_GRIDS / f"{name}.toml").read_text())
        keys |= {"seed"} if "seeds" in grid else set()
        keys |= _keys(grid.get("training", {}))
        for axis, values in grid.get("axes", {}).items():
            if isinstance(values, list):  # a list of values of the field `axis`
                keys.add(axis)
            else:
                for cell_values in values.values():
                    keys |= _keys(cell_values)
    return keys - GRID_ONLY_KEYS


def field_names(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def test_every_training_field_is_set_by_a_recipe_or_a_product_grid_or_is_a_user_knob():
    assert len(set(USER_KNOBS)) == len(USER_KNOBS) and set(USER_KNOBS) <= field_names(DQNConfig), USER_KNOBS
    chosen = recipe_keys() | grid_keys()
    assert not set(USER_KNOBS) & recipe_keys(), "a field a recipe sets is the recipe's, not the user's"
    unexplained = sorted(field_names(DQNConfig) - chosen - set(USER_KNOBS))
    assert not unexplained, (f"DQNConfig fields no recipe or product grid sets and USER_KNOBS does not name: "
                             f"{unexplained}; remove them, or give each a reason in USER_KNOBS")


def test_every_lm_field_is_set_by_a_recipe_a_product_grid_or_the_agent_or_is_a_user_knob():
    knobs, per_run = lm_qnetwork.USER_KNOBS, lm_qnetwork.SET_BY_AGENT
    assert set(knobs) | set(per_run) <= field_names(LMQNetworkConfig) and not set(knobs) & set(per_run)
    chosen = {k.removeprefix("lm.") for k in recipe_keys() | grid_keys() if k.startswith("lm.")}
    unexplained = sorted(field_names(LMQNetworkConfig) - chosen - set(knobs) - set(per_run))
    assert not unexplained, (f"LMQNetworkConfig fields nothing sets and USER_KNOBS does not name: {unexplained}; "
                             "remove them, or give each a reason in lmag_core.agents.lm_qnetwork.USER_KNOBS")


def test_the_agent_sets_the_lm_fields_it_claims_from_the_site_and_the_training_config():
    config = DQNConfig.for_agent("lm", "lab", seed=7, dueling=False,
                                 lm={"seq_len": 5, "seed": 1, "dueling": True, "cache_size": 16})
    built = make_agent(config, 7).network.config  # zaragoza's 7 soil layers: 23 values
    assert {name: getattr(built, name) for name in lm_qnetwork.SET_BY_AGENT} == {"seq_len": 25, "seed": 7,
                                                                                 "dueling": False}


@pytest.mark.parametrize("cls", [DQNConfig, LMQNetworkConfig])
def test_a_stored_config_loads_with_retired_options_at_their_defaults_only(cls):
    assert cls.RETIRED and not set(cls.RETIRED) & field_names(cls)  # removed, not hidden
    stored = {**cls().to_dict(), **cls.RETIRED}
    assert cls.from_saved(stored) == cls()
    with pytest.raises(ConfigError, match="unknown"):  # a config given now (flags, --set, code) cannot set one
        cls.from_dict(stored)
    for key in cls.RETIRED:
        with pytest.raises(ConfigError, match=rf"{cls.__name__}\.{key} is not an option any more"):
            cls.from_saved({**stored, key: "another value"})
    if cls is DQNConfig:  # and the LM settings nested in a training config
        nested = {**stored, "lm": {**LMQNetworkConfig().to_dict(), **LMQNetworkConfig.RETIRED}}
        assert DQNConfig.from_saved(nested) == DQNConfig()


def test_every_shipped_policys_stored_configs_load():
    for name in shipped.read_manifest()["policies"]:
        assert shipped.trained_on(name).site == name.split("/")[0]  # the training config in the manifest
        lm_config = shipped.REGISTRY / name / "lm" / "config.json"
        if lm_config.is_file():  # the LM network's own config, in the shipped folder
            assert LMQNetworkConfig.from_saved(json.loads(lm_config.read_text())).mode == "frozen"
