"""The lab's widgets, driven through their handlers on the real DSSAT environment and the real MiniLM agent."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from lab import PolicyComparison, RewardWeightsWidget, SeasonStepper, TrainingMonitor
from lab.plots import q_grid
from lab.training_monitor import lmag_trainer
from lmag_core import PRESETS, DSSATMaizeEnv, RewardWeights
from lmag_core.season import Season, untrained_agent
from lmag_core.training.runs import read_log


@pytest.fixture(scope="module")
def lm_agent():
    return untrained_agent("lm", site="florida")


@pytest.fixture
def stepper(lm_agent):
    s = SeasonStepper(site="florida", seed=0)
    s.add_agent("lm (untrained)", lm_agent)
    yield s
    s.season.close()


# -- RewardWeightsWidget ------------------------------------------------------------------------------
def test_preset_rf5_sets_w4_to_5():
    w = RewardWeightsWidget("RF1")
    seen = []
    w.observe(seen.append)
    w.preset.value = "RF5"
    assert w.weights == PRESETS["RF5"] and w.weights.w4 == 5.0
    assert w.sliders["w4"].value == 5.0
    assert r"5\,L_t" in w.equation.value and "leaching" in w.equation.value
    assert seen == [PRESETS["RF5"]]


@pytest.mark.parametrize("text", ["1, nan, 2, 3", "1, 2", "a, b, c, d", "inf 1 1 1", "-1, 0, 0, 0", ""])
def test_invalid_custom_weights_show_a_message_and_change_nothing(text):
    w = RewardWeightsWidget("RF2")
    assert w.on_apply_text(text) is False
    assert "Not applied" in w.message.value
    assert w.weights == PRESETS["RF2"] and w.preset.value == "RF2"


def test_custom_weights_apply_and_sliders_follow():
    w = RewardWeightsWidget("RF1")
    assert w.on_apply_text("0.2; 1; 0.5; 2")
    assert w.weights == RewardWeights(0.2, 1.0, 0.5, 2.0)
    assert w.preset.value == "custom" and w.message.value == ""
    assert [w.sliders[n].value for n in ("w1", "w2", "w3", "w4")] == [0.2, 1.0, 0.5, 2.0]
    w.sliders["w3"].value = 1.1  # a slider move that lands on no preset stays custom
    assert w.weights.w3 == 1.1 and w.preset.value == "custom"
    w.on_apply_text("0.158, 0.79, 1.1, 0")  # typed weights equal to a preset select it
    assert w.preset.value == "RF1"


# -- SeasonStepper ------------------------------------------------------------------------------------
def test_q_grid_rows_are_nitrogen_and_columns_irrigation():
    grid = q_grid(np.arange(25))
    assert grid[1, 0] == 1  # action 1: 40 kg N, 0 mm
    assert grid[0, 1] == 5  # action 5: 0 kg N, 6 mm
    assert grid[4, 4] == 24


def test_step_advances_the_day_and_updates_the_q_heatmap(stepper, lm_agent):
    before = np.array(stepper.q_heatmap.data[0].z, dtype=float)
    assert stepper.day == 0 and np.isfinite(before).all()
    stepper.on_step()
    assert stepper.day == 1 and stepper.day_slider.value == 1 and stepper.day_slider.max == 1
    after = np.array(stepper.q_heatmap.data[0].z, dtype=float)
    expected = q_grid(lm_agent.q_values(stepper.season.obs))
    np.testing.assert_allclose(after, expected, rtol=1e-5, atol=1e-6)
    assert not np.allclose(after, before)
    i, j = np.unravel_index(np.argmax(after), after.shape)
    assert (stepper.q_heatmap.data[1].y[0], stepper.q_heatmap.data[1].x[0]) == (i, j)  # the greedy star
    assert "lmag-day-number'>1<" in stepper.day_label.value
    assert "Cumulative nitrogen fertilizer applied is" in stepper.sentence.value
    assert "[CLS]" in stepper.tokens.value and "[SEP]" in stepper.tokens.value
    assert len(stepper.growth.data[0].x) == 2


def test_step_week_view_day_and_override(stepper):
    stepper.override.value = True
    stepper.n_choice.value, stepper.w_choice.value = 80.0, 12.0
    stepper.on_step_week()
    assert stepper.day == 7
    first = stepper.season.history[1]
    assert (first.n_kg_ha, first.irrigation_mm) == (80.0, 12.0)
    assert stepper.season.history[0].decision.source == "manual"
    assert stepper.override.value is False  # an override is for one day
    stepper.on_view_day(0)
    assert "lmag-day-number'>0<" in stepper.day_label.value and "applied on day 1" in stepper.action.value
    assert "manual override" in stepper.action.value
    stepper.day_slider.value = 3  # the slider calls the same handler
    assert "lmag-day-number'>3<" in stepper.day_label.value


def test_state_table_and_frame_read_scalars_and_layers(stepper):
    """Scalars (shape-(1,) arrays in the observation) show and tabulate as numbers, sw per layer."""
    stepper.on_step_week()
    obs = stepper.season.obs
    assert obs["dap"].shape == (1,) and obs["dap"].item() > 0
    table = stepper.state_table.value
    assert f"<td style='text-align:right'>{obs['dap'].item():g}</td>" in table  # "6", not "[6.]"
    assert ", ".join(f"{x:.3f}" for x in obs["sw"]) in table
    frame = stepper.season.frame()
    assert frame["dap"].tolist() == [r.obs["dap"].item() for r in stepper.season.history]
    assert {"sw_mean", "sw1", "sw9"} <= set(frame.columns) and not {"sw", "dap_mean", "dap1"} & set(frame.columns)
    assert frame["sw3"].iloc[-1] == obs["sw"][2].item()
    env = DSSATMaizeEnv(site="florida", action_format="dict", observation="vector")
    with pytest.raises(ValueError, match="observation='dict'"):
        Season(env=env)  # a season reads its days by name
    env.close()


def test_reward_follows_the_chosen_weights(stepper):
    stepper.on_step_week()
    stepper.reward_weights.preset.value = "RF5"
    assert f"{stepper.season.cumulative_reward(PRESETS['RF5']):,.2f}" in stepper.reward.value


def test_run_to_harvest_reaches_terminated_and_reset_returns_to_day_0():
    s = SeasonStepper(site="florida", seed=0, policy="florida-guideline")
    s.on_run()
    assert s.terminated and s.day == s.day_slider.max > 100
    assert "harvest" in s.day_label.value and "yield" in s.reward.value
    s.on_step()  # nothing left to step: a message, no exception
    assert "season is over" in s.status.value
    assert s.season.summary()["yield_kg_ha"] > 0
    s.seed.value = 3
    s.on_reset()
    assert s.day == 0 and s.day_slider.max == 0 and not s.terminated and len(s.season.history) == 1
    assert s.season.env.np_random is not None and s.season.seed == 3
    s.season.close()


def test_manual_policy_applies_the_dropdowns():
    s = SeasonStepper(site="florida", seed=0, policy="manual")
    s.n_choice.value, s.w_choice.value = 40.0, 6.0
    s.on_step()
    s.on_step()
    assert [r.n_kg_ha for r in s.season.history[1:]] == [40.0, 40.0]
    assert s.q_heatmap.data[1].x == ()  # no Q-values for a manual policy: nothing marked
    s.season.close()


# -- PolicyComparison ---------------------------------------------------------------------------------
def test_policy_comparison_table_and_chart():
    p = PolicyComparison(site="florida", policies=["florida-guideline", "null"])
    table = p.on_run()
    assert list(table["policy"]) == ["florida-guideline", "null"]
    assert {"n_kg_ha", "irrigation_mm", "yield_kg_ha", *PRESETS} <= set(table.columns)
    assert table.loc[0, "n_kg_ha"] == 360.0 and table.loc[1, "n_kg_ha"] == 0.0
    np.testing.assert_allclose(p.chart.data[0].y, table["RF1"])
    p.metric.value = "yield_kg_ha"
    np.testing.assert_allclose(p.chart.data[0].y, table["yield_kg_ha"])
    assert "<b>" in p.table_html.value and "Yield (kg/ha)" in p.table_html.value
    p.policies.value = ()
    p.on_run()
    assert "select at least one policy" in p.status.value


# -- TrainingMonitor ----------------------------------------------------------------------------------
def _row(i):
    return {"episode": i, "return": 100.0 * i, "epsilon": 0.9 ** i, "yield_kg_ha": 9000 + i}


def test_monitor_opens_an_existing_log(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "episodes.jsonl").write_text("".join(json.dumps(_row(i)) + "\n" for i in range(3)) + '{"episode": 3, "ret')
    m = TrainingMonitor()
    m.on_open(run)
    assert m.episodes == 3
    assert list(m.figure.data[0].y) == [0.0, 100.0, 200.0] and list(m.figure.data[2].y) == [9000, 9001, 9002]
    assert "3 episodes" in m.status.value
    m.on_open(tmp_path / "missing")
    assert "No log" in m.status.value


def test_monitor_start_stop_in_a_background_thread(tmp_path):
    def trainer(run_dir, should_stop):
        run_dir.mkdir(parents=True, exist_ok=True)
        with (run_dir / "episodes.jsonl").open("a") as f:
            for i in range(1000):
                if should_stop():
                    return i
                f.write(json.dumps(_row(i)) + "\n")
                f.flush()
                time.sleep(0.05)

    m = TrainingMonitor(tmp_path / "run", trainer=trainer, poll_s=0.05)
    m.on_start()
    assert m.running and m.start_button.disabled and not m.stop_button.disabled
    assert threading.current_thread() is threading.main_thread()  # the caller is free meanwhile
    deadline = time.time() + 10
    while len(read_log(tmp_path / "run")) < 3 and time.time() < deadline:
        time.sleep(0.05)
    m.on_stop()
    assert m.wait(10)
    assert not m.running and m.error is None and 3 <= m.episodes == m.result < 1000
    assert not m.start_button.disabled and m.stop_button.disabled
    assert len(m.figure.data[0].y) == m.episodes


def test_monitor_shows_a_failed_training(tmp_path):
    def trainer(run_dir, should_stop):
        raise ValueError("no such site")

    m = TrainingMonitor(tmp_path / "run", trainer=trainer)
    m.on_start()
    m.wait(10)
    assert "Training failed" in m.status.value and "no such site" in m.status.value


@pytest.mark.slow
def test_monitor_trains_with_lmag_core_and_stops(tmp_path):
    from lmag_core.agents.dqn import DQNConfig

    config = DQNConfig.for_agent("mlp", site="florida", episodes=200, max_episode_steps=8, batch_size=8,
                                 learning_starts=8, checkpoint_every=1)
    m = TrainingMonitor(tmp_path / "run", trainer=lmag_trainer(config), poll_s=0.2)
    m.on_start()
    deadline = time.time() + 120
    while m.running and len(read_log(m.log_path)) < 2 and time.time() < deadline:
        time.sleep(0.2)
    m.on_stop()
    assert m.wait(60) and m.error is None
    assert 2 <= m.episodes < 200
    assert {"return", "epsilon", "yield_kg_ha"} <= set(m.log.columns)
    assert (tmp_path / "run" / "config.json").is_file()
    # The stopped run's checkpoint is a policy the stepper can use (by its folder).
    s = SeasonStepper(site="florida", seed=0)
    s.add_agent("trained", tmp_path / "run")
    s.on_step()
    assert s.day == 1 and s.season.history[0].decision.q_values is not None
    s.season.close()


def test_lmag_core_imports_no_ui_library():
    code = ("import sys, lmag_core, lmag_core.season, lmag_core.evaluation, lmag_core.training.loop; "
            "bad = [m for m in ('ipywidgets', 'plotly', 'IPython', 'ipykernel') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
