"""Missing sensors at evaluation: what the policy observes loses variables, the season (info) does not."""

import numpy as np
import pytest
import torch

from lmag_core import DSSATMaizeEnv
from lmag_core.agents.dqn import DQNConfig
from lmag_core.agents.policy import make_agent
from lmag_core.env.play import MissingSensors, play
from lmag_core.errors import ConfigError
from lmag_core.evaluation import missing_sensors_study
from lmag_core.text import CompactEncoder
from lmag_core.variables import variable


def seasons(fill: str, from_day: int, days: int = 8):
    """The wrapped observations and the true ones of the same days (the same actions on a twin env)."""
    shown_env = MissingSensors(DSSATMaizeEnv(site="florida"), ["xlai", "sw"], fill=fill, from_day=from_day)
    true_env = DSSATMaizeEnv(site="florida")
    shown, info_shown = [shown_env.reset(seed=1)[0]], []
    true, info_true = [true_env.reset(seed=1)[0]], []
    for _ in range(days):
        obs, _, _, _, info = shown_env.step(7)
        shown.append(obs), info_shown.append(info)
        obs, _, _, _, info = true_env.step(7)
        true.append(obs), info_true.append(info)
    return shown, true, info_shown, info_true


def test_each_fill_hides_from_its_day_and_the_season_stays_true():
    shown, true, info_shown, info_true = seasons("absent", from_day=3)
    assert [i["leached_kg_ha"] for i in info_shown] == [i["leached_kg_ha"] for i in info_true]
    assert all(np.array_equal(shown[d]["sw"], true[d]["sw"]) for d in range(3))  # read until day 3
    assert all(np.isnan(shown[d]["sw"]).all() and np.isnan(shown[d]["xlai"]).all() for d in range(3, 9))
    assert all(np.array_equal(shown[d]["dap"], true[d]["dap"]) for d in range(9))  # the others are read
    shown, _, _, _ = seasons("mid", from_day=0)
    sw = variable("sw")
    assert all(np.allclose(o["sw"], (sw.low + sw.high) / 2) for o in shown)
    shown, true, _, _ = seasons("last", from_day=2)
    assert all(np.array_equal(o["sw"], true[1]["sw"]) for o in shown[2:])  # stuck at day 1's reading
    assert not np.array_equal(true[1]["sw"], true[8]["sw"])  # while the soil's water moved on


def test_bad_sensor_settings_are_one_line_errors():
    env = DSSATMaizeEnv(site="florida")
    for kwargs, words in [({"missing": ["nope"]}, "not observed variables"), ({"missing": []}, "not observed"),
                          ({"missing": ["sw"], "fill": "zero"}, "is one of absent, mid, last"),
                          ({"missing": ["sw"], "fill": "last"}, "from_day >= 1")]:
        with pytest.raises(ConfigError, match=words) as err:
            MissingSensors(env, **kwargs)
        assert "\n" not in str(err.value)


def test_the_lm_reads_a_sentence_without_the_missing_values():
    env = MissingSensors(DSSATMaizeEnv(site="florida"), ["xlai"], fill="absent")
    obs, _ = env.reset(seed=1)
    full, _ = DSSATMaizeEnv(site="florida").reset(seed=1)
    encoder = CompactEncoder()
    ids, mask = encoder.encode_ids_batch([full, obs])
    where = 1 + encoder.normaliser.flat_names.index("xlai")  # after [CLS]
    assert mask[0].all() and mask[1].sum() == mask.shape[1] - 1 and mask[1, where] == 0
    assert ids[1, where] == encoder.table.pad_id and np.array_equal(np.delete(ids[0], where), np.delete(ids[1], where))
    assert len(encoder.encode(obs).split()) == len(encoder.encode(full).split()) - 1
    agent = make_agent(DQNConfig.for_agent("lm", "lab", site="florida"), encoder.normaliser.n_layers)
    q_full, q_missing = agent.q_values_batch(agent.preprocess_batch([full, obs]))
    assert np.isfinite(q_missing).all() and not np.allclose(q_full, q_missing)
    alone = agent.q_values_batch(agent.preprocess_batch([full]))[0]
    with torch.no_grad():  # a batch without a missing value takes the unmasked path, as before sensors could go
        unmasked = agent.network.q_values(torch.as_tensor(ids[:1])).numpy()[0]
    assert np.array_equal(alone, unmasked) and np.allclose(q_full, alone, atol=1e-6)


def test_the_mlp_needs_a_fill_and_plays_a_season_with_one():
    agent = make_agent(DQNConfig.for_agent("mlp", "lab", site="florida"), 9)
    with pytest.raises(ConfigError, match="fill='mid' or fill='last'"):
        play(agent, site="florida", max_episode_steps=3, sensors={"missing": ["sw"], "fill": "absent"})
    result = play(agent, site="florida", max_episode_steps=5, sensors={"missing": ["sw", "xlai"], "fill": "mid"})
    assert len(result.episodes) == 1 and np.isfinite(result.summary.loc["mean", "RF1"])


def test_a_missing_sensors_study_plays_each_drawn_set_against_all_read():
    agent = make_agent(DQNConfig.for_agent("mlp", "lab", site="florida"), 9)
    table = missing_sensors_study(agent, k_values=(1, 2), draws=2, fill="mid", site="florida", max_episode_steps=4)
    assert list(table["k"]) == [0, 1, 1, 2, 2] and table.loc[0, "change_pct"] == 0.0
    assert all(len(m.split()) == k for m, k in zip(table["missing"], table["k"], strict=True))
    assert table.loc[1:, "missing"].is_unique  # distinct sets
    with pytest.raises(ConfigError, match="choose 1..17"):
        missing_sensors_study(agent, k_values=(40,), site="florida")
