"""Faults of run folders and of the ``lmag`` command, made with real files and real processes (docs/faults.md).

Damaged checkpoint files, configs and pointers give one-line errors naming the file and leave the run folder
as it was; ``--resume`` falls back to the previous checkpoint; a pointer cannot load another run's files; a
second process cannot train a run that one holds; a start that fails leaves nothing that blocks a retry;
inputs that would do nonsense are refused before anything runs.
"""

import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import needs_data

from lmag_core.agents.dqn import DQNConfig
from lmag_core.cli import main
from lmag_core.policies.catalog import load_policy
from lmag_core.training import runs
from lmag_core.training.loop import EPISODE_LOG, read_log
from lmag_core.training.runs import RunFileError, RunLockedError

TINY = ["--agent", "mlp", "--site", "florida", "--max-episode-steps", "4", "--set", "batch_size=8",
        "--set", "buffer_size=100", "--set", "checkpoint_every=1", "--hidden", "16", "--no-progress"]


def lmag(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "lmag_core.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def one_line_error(result, code: int, *words: str) -> str:
    """The process exited ``code`` with a single ``lmag <cmd>: error:`` line holding ``words``, no traceback."""
    lines = [line for line in result.stderr.splitlines()  # less argparse's usage and transformers' load bar
             if line.strip() and not line.startswith(("usage:", " ")) and "Loading weights" not in line]
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr and len(lines) == 1 and ": error: " in lines[0], result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def base_run(tmp_path_factory) -> Path:
    """A finished 2-episode run: latest-ep000002 (previous: latest-ep000001) and a best checkpoint."""
    run = tmp_path_factory.mktemp("base") / "run"
    assert main(["train", *TINY, "--episodes", "2", "--out", str(run)]) == 0
    return run


@pytest.fixture
def run(base_run, tmp_path) -> Path:
    """A copy of the base run to damage."""
    return Path(shutil.copytree(base_run, tmp_path / "run", symlinks=True))


def latest(run: Path, name: str = "latest-ep000002") -> Path:
    return run / "checkpoints" / name


# -- 1. damaged files, checksums, fallback ----------------------------------------------------------------
def test_pointers_carry_run_id_checksums_and_the_previous_checkpoint(base_run):
    pointer = json.loads((base_run / "latest.json").read_text())
    assert pointer["checkpoint"] == "latest-ep000002" and pointer["episodes_done"] == 2
    assert pointer["run_id"] == json.loads((base_run / "run.json").read_text())["run_id"]
    assert pointer["files"] == runs.checksums(latest(base_run)) and "optimizer.pt" in pointer["files"]
    assert pointer["previous"]["checkpoint"] == "latest-ep000001"
    assert pointer["previous"]["files"] == runs.checksums(latest(base_run, "latest-ep000001"))
    best = json.loads((base_run / "best.json").read_text())
    assert "previous" not in best and (base_run / "checkpoints" / best["checkpoint"]).is_dir()
    assert runs.verify_checkpoint(base_run) == latest(base_run)
    assert not (base_run / "lock").exists()  # released (and removed) when training ended


@pytest.mark.parametrize("damage", ["agent/model.safetensors", "optimizer.pt", "replay.safetensors"])
def test_resume_falls_back_to_the_previous_checkpoint(run, damage):
    path = latest(run) / damage
    path.write_bytes(path.read_bytes()[:100])  # truncated
    result = lmag("train", "--resume", run, "--episodes", "3", "--no-progress")
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    assert f"lmag train: warning: {path}: damaged" in result.stderr
    assert "resuming from the previous checkpoint latest-ep000001" in result.stderr
    assert "episode 1 (as numbered in episodes.jsonl) will be re-run" in result.stderr
    assert f"lmag train: note: {run}: the run's length changes from 2 to 3 episodes" in result.stderr
    assert [r["episode"] for r in read_log(run / EPISODE_LOG)] == [0, 1, 2]  # each episode once
    pointer = json.loads((run / "latest.json").read_text())
    assert (pointer["checkpoint"], pointer["previous"]["checkpoint"]) == ("latest-ep000003", "latest-ep000002")
    assert runs.verify_checkpoint(run, "latest", pointer["previous"])  # the damaged folder was written anew
    assert json.loads((run / "config.json").read_text())["episodes"] == 3


def test_no_good_checkpoint_is_one_line_and_the_folder_is_untouched(run):
    (latest(run) / "agent" / "model.safetensors").write_bytes(b"\0" * 10)
    (latest(run, "latest-ep000001") / "optimizer.pt").write_text("not a torch file")
    before = snapshot(run)
    result = lmag("train", "--resume", run, "--episodes", "5", "--no-progress")
    line = one_line_error(result, 1, f"lmag train: error: {latest(run) / 'agent' / 'model.safetensors'}: damaged",
                          "the previous checkpoint is damaged too", "optimizer.pt", "lmag train --out")
    assert snapshot(run) == before, line  # not even config.json's episodes


@pytest.mark.parametrize("name", ["config.json", "latest.json", "run.json"])
def test_damaged_run_file_is_one_line_and_the_folder_is_untouched(run, name):
    (run / name).write_text('{"torn')
    before = snapshot(run)
    result = lmag("train", "--resume", run, "--episodes", "4", "--no-progress")
    one_line_error(result, 1, f"lmag train: error: {run / name}: ", "restore it from a copy")
    assert snapshot(run) == before


def test_a_pointer_without_checksums_or_a_run_without_run_json_is_refused(run):
    """Every run has run.json and checksummed pointers from its start: without them nothing loads from it."""
    (run / "latest.json").write_text(json.dumps({"checkpoint": "latest-ep000002", "run_id": runs.run_id(run)}))
    with pytest.raises(RunFileError, match="latest.json: has no checksums"):
        runs.verify_checkpoint(run, "latest")
    (run / "run.json").unlink()
    with pytest.raises(RunFileError, match="run.json: missing"):
        load_policy(run, "best")
    before = snapshot(run)
    result = lmag("train", "--resume", run, "--no-progress")
    one_line_error(result, 1, f"lmag train: error: {run / 'run.json'}: missing", "restore it from a copy")
    assert snapshot(run) == before


def test_damaged_best_checkpoint_names_the_file_and_the_other_checkpoint(run, capsys):
    best = run / "checkpoints" / json.loads((run / "best.json").read_text())["checkpoint"]
    (best / "agent" / "model.safetensors").write_bytes(b"\x08\0\0\0\0\0\0\0{}")
    result = lmag("evaluate", "--policy", run, "--site", "florida", "--max-episode-steps", "2")
    one_line_error(result, 1, f"lmag evaluate: error: {best / 'agent' / 'model.safetensors'}: damaged",
                   "--checkpoint latest")
    assert main(["evaluate", "--policy", str(run), "--checkpoint", "latest", "--site", "florida",
                 "--max-episode-steps", "2"]) == 0
    assert "| run |" in capsys.readouterr().out


def test_a_truncated_agent_folder_names_its_weights(run):
    agent = latest(run) / "agent"
    (agent / "model.safetensors").write_bytes((agent / "model.safetensors").read_bytes()[:50])
    with pytest.raises(RunFileError, match="model.safetensors: damaged or not the expected file"):
        load_policy(agent)
    (agent / "agent.json").write_text('{"agent": "mlp"')
    with pytest.raises(RunFileError, match="agent.json: damaged"):
        load_policy(agent)


# -- 1b. a pointer loads only this run's checkpoints ---------------------------------------------------------
def test_a_pointer_cannot_load_another_runs_checkpoint(run, base_run, tmp_path):
    other = Path(shutil.copytree(base_run, tmp_path / "other"))
    (other / "run.json").write_text(json.dumps({"run_id": "0123456789abcdef"}))  # another run's identity
    shutil.copy(other / "latest.json", tmp_path / "foreign.json")
    foreign = json.loads((tmp_path / "foreign.json").read_text())
    foreign["run_id"] = "0123456789abcdef"
    cases = {
        "belongs to another run": foreign,
        "not a checkpoint folder of this run": {**foreign, "run_id": runs.run_id(run),
                                                "checkpoint": f"../../other/checkpoints/{foreign['checkpoint']}"},
        "has no run_id": {"checkpoint": "latest-ep000002"},
    }
    for message, pointer in cases.items():
        (run / "latest.json").write_text(json.dumps(pointer))
        with pytest.raises(RunFileError, match=message):
            runs.verify_checkpoint(run, "latest")
        with pytest.raises(RunFileError, match=message):
            load_policy(run, "latest")
    # absolute path, and a link out of this run's checkpoints/
    (run / "latest.json").write_text(json.dumps({**foreign, "run_id": runs.run_id(run),
                                                 "checkpoint": str(latest(other))}))
    with pytest.raises(RunFileError, match="not a checkpoint folder of this run"):
        runs.checkpoint_dir(run, "latest")
    shutil.copy(base_run / "latest.json", run / "latest.json")
    shutil.rmtree(latest(run))
    latest(run).symlink_to(latest(other), target_is_directory=True)
    with pytest.raises(RunFileError, match="symbolic link"):
        runs.verify_checkpoint(run, "latest")
    theirs = snapshot(other)
    result = lmag("train", "--resume", run, "--no-progress")  # falls back to its own previous checkpoint
    assert result.returncode == 0 and "latest.json: names" in result.stderr and "symbolic link" in result.stderr
    assert not latest(run).is_symlink() and snapshot(other) == theirs  # the other run was neither read nor changed


# -- 2. the lock --------------------------------------------------------------------------------------------
def test_a_second_process_is_refused_while_one_trains(tmp_path):
    run = tmp_path / "run"
    slow = [*TINY, "--max-episode-steps", "30"]  # long seasons: the holder trains all through the test
    first = subprocess.Popen([sys.executable, "-m", "lmag_core.cli", "train", *slow, "--episodes", "500",
                              "--n-envs", "2", "--out", str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 180
        while time.time() < deadline and not read_log(run / EPISODE_LOG) and first.poll() is None:
            time.sleep(0.1)
        assert first.poll() is None, first.stderr.read().decode()
        holder = json.loads((run / "lock").read_text())
        assert holder["pid"] == first.pid and holder["command"].startswith("lmag train")
        result = lmag("train", *TINY, "--out", run)
        one_line_error(result, 2, "already holds a run")  # a new run: refused before it builds anything
        result = lmag("train", "--resume", run, "--no-progress")
        one_line_error(result, 1, f"is in use by process {first.pid} (lmag train", f"kill {first.pid}")
        # the kernel drops the lock of a killed holder
        assert first.poll() is None, first.stderr.read().decode()
        first.send_signal(signal.SIGKILL)
        first.wait()
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    done = json.loads((run / "latest.json").read_text())["episodes_done"]
    assert (run / "lock").exists()  # a stale lock file: taken over, not an obstacle
    result = lmag("train", "--resume", run, "--episodes", done + 1, "--no-progress")
    assert result.returncode == 0, result.stderr
    assert [r["episode"] for r in read_log(run / EPISODE_LOG)] == list(range(done + 1))
    assert not (run / "lock").exists()


def _hold_and_die(run: Path, pid_file: Path) -> None:
    """In a forked process: take the lock, fork a worker (as AsyncVectorEnv does), die without releasing."""
    held = runs.lock(run)
    held.__enter__()
    worker = multiprocessing.get_context("fork").Process(target=time.sleep, args=(60,))
    worker.start()
    pid_file.write_text(str(worker.pid))
    os._exit(0 if held else 1)  # like kill -9: no release, no unlink


def test_the_lock_refuses_a_second_holder_and_a_dead_holders_workers_do_not_keep_it(tmp_path):
    with runs.lock(tmp_path):
        with pytest.raises(RunLockedError, match=f"in use by process {os.getpid()}"):
            with runs.lock(tmp_path):
                pass
    holder = multiprocessing.get_context("fork").Process(target=_hold_and_die, args=(tmp_path, tmp_path / "pid"))
    holder.start()
    holder.join()
    worker = int((tmp_path / "pid").read_text())
    try:
        assert json.loads((tmp_path / "lock").read_text())["pid"] == holder.pid  # a stale lock file
        started = time.time()
        with runs.lock(tmp_path):  # taken over at once: the worker closed its copy of the descriptor at fork
            assert time.time() - started < 2
            os.kill(worker, 0)  # the worker still lives
    finally:
        os.kill(worker, signal.SIGKILL)


# -- 3. a failed start leaves nothing behind --------------------------------------------------------------
@pytest.mark.parametrize("args, code, message", [
    (["--agent", "lm", "--mode", "top-k", "--top-k", "99"], 2, "top_k must lie in 1..6"),
    (["--agent", "lm", "--encoder", "/no/such/encoder"], 1, "is neither a local folder nor in the Hugging Face"),
    (["--agent", "mlp", "--max-episode-steps", "0"], 2, "must be a positive integer, got 0"),
])
def test_a_start_that_fails_writes_nothing(tmp_path, args, code, message):
    result = lmag("train", "--site", "florida", *args, "--no-progress", "--out", tmp_path / "run")
    one_line_error(result, code, message)
    assert not (tmp_path / "run").exists()


def test_a_failed_starts_folder_is_reused_and_cannot_be_resumed(tmp_path):
    """A folder with only config.json (what a crashed start used to leave): resume says why, a new run takes it."""
    run = tmp_path / "run"
    run.mkdir()
    DQNConfig.for_agent("lm", site="florida", lm={"mode": "top-k", "top_k": 99}).to_json(run / "config.json")
    result = lmag("train", "--resume", run, "--no-progress")
    one_line_error(result, 1, f"{run / 'config.json'}: cannot build the lm-top-k agent", "start a new run")
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]
    result = lmag("train", *TINY, "--episodes", "1", "--out", run)
    assert result.returncode == 0, result.stderr
    assert json.loads((run / "config.json").read_text())["agent"] == "mlp" and len(read_log(run)) == 1


# -- 4. inputs that would do nonsense ---------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["evaluate", "--policy", "null", "--episodes", "0"], "argument --episodes: must be a positive integer, got 0"),
    (["baseline", "--episodes", "-3"], "argument --episodes: must be a positive integer, got -3"),
    (["evaluate", "--policy", "null", "--site", "florida", "--out", "."], "--out '.' is a folder"),
    (["baseline", "--site", "florida", "--out", "/proc/no/such"], "cannot make its folder"),
])
def test_nonsense_evaluation_inputs_are_usage_errors(args, message, capsys):
    started = time.time()
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert time.time() - started < 30  # refused before any season ran


def test_resume_refuses_flags_that_would_change_the_run(run, capsys):
    before = snapshot(run)
    for args, said in [
        (["--site", "florida-1982"], "site 'florida' -> 'florida-1982'"),
        (["--agent", "lm"], "agent 'mlp' -> 'lm'"),
        (["--weights", "1,2,3"], "reward 'RF1' -> '1,2,3'"),
        (["--reward", "RF3", "--recipe", "lab"], "recipe 'paper' -> 'lab'"),
        (["--set", "gamma=0.5", "--set", "lm.pooling=cls"], "gamma 0.99 -> 0.5, lm.pooling 'flatten' -> 'cls'"),
        (["--config", str(run / "config.json")], "--config cannot change a run"),
        (["--out", str(run.parent / "elsewhere")], "--out cannot move a run"),
        (["--set", "double_dqn=maybe"], "double_dqn must be true or false"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(["train", "--resume", str(run), *args])
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and said in err, err
    assert snapshot(run) == before
    # flags equal to the run's own settings are no change
    assert main(["train", "--resume", str(run), "--site", "florida", "--agent", "mlp", "--hidden", "16",
                 "--no-progress"]) == 0
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--resume", str(run), "--episodes", "1", "--no-progress"])
    assert exit_info.value.code == 2 and "has done 2 episodes already" in capsys.readouterr().err


@needs_data
def test_an_agent_on_a_site_with_another_soil_says_so(base_run):
    result = lmag("evaluate", "--policy", base_run, "--site", "zaragoza-1995", "--max-episode-steps", "2")
    one_line_error(result, 2, "reads a soil of 9 layers", "site 'zaragoza-1995' has 7")
