"""The ``lmag`` command: help, clear usage errors (exit 2, no traceback), train -> evaluate, baselines."""

import subprocess
import sys

import pandas as pd
import pytest
from conftest import needs_data

from lmag_core.cli import main
from lmag_core.training.loop import EPISODE_LOG, read_log


def lmag(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "lmag_core.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("command", [[], ["train"], ["evaluate"], ["baseline"], ["data"]])
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*command, "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: lmag")
    if command == ["train"]:
        assert "--resume" in out and "--weights" in out and "--mode" in out


@pytest.mark.parametrize("args, message", [
    (["train", "--site", "atlantis"], "unknown site 'atlantis'"),
    (["train", "--weights", "0.158,abc,1.1"], "must be numbers"),
    (["train", "--weights", "1,2"], "need 3 or 4 numbers"),
    (["train", "--reward", "RF9"], "unknown reward preset"),
    (["train", "--set", "learning_rat=1"], "expected KEY=VALUE"),
    (["train", "--agent", "mlp", "--set", "tau=0"], "tau must lie in"),
    (["evaluate", "--policy", "no-such-policy"], "neither a baseline"),
    (["baseline", "--site", "atlantis"], "unknown site"),
    (["train", "--agent", "transformer"], "invalid choice"),
    (["train", "--agent", "mlp", "--set", "double_dqn=maybe"], "DQNConfig.double_dqn must be true or false, got 'maybe'"),
    (["train", "--agent", "mlp", "--set", "batch_size=abc"], "DQNConfig.batch_size must be an integer, got 'abc'"),
    (["train", "--agent", "mlp", "--hidden", "0,0"], "mlp_hidden_sizes must be positive integers, got (0, 0)"),
])
def test_bad_arguments_exit_2(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_usage_error_from_the_console_has_no_traceback():
    result = lmag("train", "--site", "atlantis", "--weights", "1,2,3", timeout=120)
    assert result.returncode == 2
    assert "unknown site 'atlantis'" in result.stderr and "Traceback" not in result.stderr


def test_train_custom_weights_then_evaluate_the_run(tmp_path, capsys):
    run = tmp_path / "run"
    code = main(["train", "--agent", "mlp", "--site", "florida", "--weights", "0.2,1,1,5", "--episodes", "2",
                 "--max-episode-steps", "6", "--set", "batch_size=8", "--set", "buffer_size=100",
                 "--hidden", "32,32,32,32,32", "--no-progress", "--out", str(run)])
    assert code == 0
    config = (run / "config.json").read_text()
    assert '"reward": "0.2,1,1,5"' in config and '"batch_size": 8' in config and '"train_frequency": 4' in config
    log = read_log(run / EPISODE_LOG)
    assert len(log) == 2 and log[0]["return"] == pytest.approx(log[0]["rewards"]["RF5"])  # RF5's weights
    capsys.readouterr()
    code = main(["evaluate", "--policy", str(run), "--episodes", "1", "--max-episode-steps", "6",
                 "--reward", "RF1", "--out", str(tmp_path / "eval")])
    assert code == 0
    out = capsys.readouterr().out
    assert "| run |" in out and "Return" in out
    assert pd.read_csv(tmp_path / "eval.csv").shape[0] == 1 and (tmp_path / "eval.md").is_file()
    again = lmag("train", "--agent", "mlp", "--site", "florida", "--out", str(run))
    assert again.returncode == 2 and "--resume" in again.stderr


@needs_data
def test_baseline_table(tmp_path):
    result = lmag("baseline", "--site", "florida-1982", "--out", str(tmp_path / "baselines"))
    assert result.returncode == 0, result.stderr
    table = pd.read_csv(tmp_path / "baselines.csv", index_col=0, keep_default_na=False)
    assert list(table.index) == ["florida-guideline", "zaragoza-survey", "gym-dssat-expert", "lean", "null"]
    assert table.loc["florida-guideline", "RF1"].startswith("1051.6")
    assert "| florida-guideline |" in result.stdout


def test_evaluate_noise_table6(tmp_path, capsys):
    code = main(["evaluate", "--policy", "null", "--site", "florida", "--noise", "table6", "--episodes", "1",
                 "--out", str(tmp_path / "noise")])  # whole seasons: null applies nothing, so no re-runs
    assert code == 0
    out = capsys.readouterr().out
    assert "| combined |" in out and "decrease_pct" in out
    table = pd.read_csv(tmp_path / "noise.csv", index_col=0)
    assert len(table) == 11 and (table["decrease_pct"] == 0).all()  # the null policy ignores observations
    header = (tmp_path / "noise.md").read_text().splitlines()[:4]  # the file says what made it
    assert header[0] == "# Table 6, measurement noise: null"
    assert "lmag evaluate --policy null --site florida --noise table6 --episodes 1 --seed 0" in header[2]
