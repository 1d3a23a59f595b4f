"""Shipped policies: export to the compact form, load by name, refuse damage, keep the budget, reproduce the rows.

Real DSSAT seasons, the real MiniLM. Sources are small seeded runs made here (an MLP and a frozen-MiniLM LM
agent) shipped into a scratch registry; the last tests check the package's own registry and replay, for
every policy its manifest lists, the season its results row records.
"""

import contextlib
import io
import json
import re
import shutil

import numpy as np
import pytest
import torch
from conftest import needs_data
from safetensors.torch import load_file, save_file

from lmag_core import DSSATMaizeEnv
from lmag_core.agents.dqn import DQNConfig
from lmag_core.agents.policy import Agent, make_agent
from lmag_core.cli import main
from lmag_core.errors import ShippingError, UnknownPolicyError
from lmag_core.policies import shipped, shipping
from lmag_core.policies.catalog import load_policy, policy_names
from lmag_core.text.tokens import bundled_model_dir
from lmag_core.training import runs
from lmag_core.training.loop import TrainState, save_checkpoint
from lmag_core.training.runs import RunFileError

pytestmark = needs_data

MLP, LM = "florida-1982/RF1/mlp", "florida-1982/RF1/lm"
# float16 keeps 11 significant bits: each weight moves by at most 2^-11 ~ 4.9e-4 of itself, and the errors of
# a layer's sum partly cancel; the Q-values of these agents move by <= 6e-4 of their largest magnitude
Q_TOLERANCE = 2e-3


def make_run(folder, config: DQNConfig, episodes_done: int):
    """A run folder holding a seeded, untrained agent as its best checkpoint (what training writes)."""
    folder.mkdir(parents=True)
    config.to_json(folder / runs.CONFIG_FILE)
    runs.start_run(folder)
    agent = make_agent(config, 9)
    save_checkpoint(folder, "best", agent, state=TrainState(episodes_done=episodes_done))
    return folder


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    mlp = DQNConfig.for_agent("mlp", "lab", site="florida-1982", reward="RF1", seed=1)
    lm = DQNConfig.for_agent("lm", "lab", site="florida-1982", reward="RF1", seed=3,
                             lm={"mode": "frozen", "pooling": "cls"})
    return {MLP: make_run(root / "mlp", mlp, 7), LM: make_run(root / "lm", lm, 5)}


@pytest.fixture(scope="module")
def registry(tmp_path_factory, sources):
    """A scratch registry: the MLP shipped by ``lmag ship``, the LM agent by ``ship()``."""
    folder = tmp_path_factory.mktemp("registry")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["ship", str(sources[MLP]), "--name", MLP, "--command", "lmag train ...", "--commit", "abc1234",
                     "--registry", str(folder)]) == 0
    assert out.getvalue().startswith(f"shipped {MLP} (MLP 256-256-256, dueling, ") and "RF1 return" in out.getvalue()
    shipping.ship(sources[LM], LM, note="a test agent", registry=folder)
    return folder


@pytest.fixture(scope="module")
def observations():
    """Real observations of florida-1982 (fixed weather) along a season with varied actions."""
    env = DSSATMaizeEnv(site="florida-1982")
    obs, _ = env.reset(seed=0)
    out = [obs]
    for action in (0, 7, 0, 24, 3, 0, 0, 12, 5, 5, 18, 0):
        obs, *_ = env.step(action)
        out.append(obs)
    env.close()
    return out


@pytest.mark.parametrize("name", [MLP, LM])
def test_round_trip_keeps_weights_to_float16_and_the_greedy_actions(registry, sources, observations, name):
    source = Agent.load(runs.agent_folder(sources[name]))
    copy = shipped.load(name, registry)
    assert copy.name == name and type(copy) is type(source)
    trained = set(copy.network.trained_keys()) if copy.kind == "lm" else set(copy.network.state_dict())
    buffers = set(dict(copy.network.named_buffers()))  # e.g. input statistics: shipped as they are
    theirs = source.network.state_dict()
    for key, value in copy.network.state_dict().items():
        assert value.dtype == theirs[key].dtype  # computed in float32 ...
        halved = key in trained and key not in buffers and value.is_floating_point()
        expected = theirs[key].half().to(value.dtype) if halved else theirs[key]
        assert torch.equal(value, expected), key  # ... on the float16 values; the frozen encoder exactly
    states = source.preprocess_batch(observations)
    q32, q16 = source.q_values_batch(states), copy.q_values_batch(states)
    moved = np.abs(q16 - q32).max(axis=1)
    assert np.all(moved <= Q_TOLERANCE * np.abs(q32).max(axis=1))
    best_two = np.sort(q32, axis=1)[:, -2:]
    assert np.all(best_two[:, 1] - best_two[:, 0] > 2 * moved)  # so no action could flip ...
    assert np.array_equal(q16.argmax(axis=1), q32.argmax(axis=1))  # ... and none does


def test_the_manifest_records_files_source_and_the_shipped_copys_row(registry, sources):
    record = shipped.entry(MLP, registry)
    assert record["kind"] == "mlp" and record["command"] == "lmag train ..." and record["seasons_trained"] == 7
    assert record["source"]["commit"] == "abc1234" and record["source"]["checkpoint"] == "best-ep000007"
    assert DQNConfig.from_dict(record["source"]["config"]) == DQNConfig.from_json(sources[MLP] / "config.json")
    assert record["files"] == shipped.file_records(registry / MLP)
    assert record["bytes"] == sum(f["bytes"] for f in record["files"].values())
    assert record["evaluation"] == {"site": "florida-1982", "weather": "fixed", "mode": "all", "reward": "RF1",
                                    "seed": 0, "episodes": 1, "max_episode_steps": None, "torch_threads": 1}
    assert set(record["results"]) == set(shipping.RESULT_FIELDS) and record["results"]["steps"] > 100
    lm = shipped.entry(LM, registry)
    assert lm["note"] == "a test agent" and lm["seasons_trained"] == 5 and lm["encoder"]["name"] == "all-MiniLM-L6-v2"


def test_the_lm_folder_holds_only_the_head_and_loads_on_the_local_encoder(registry):
    encoder_bytes = (bundled_model_dir() / "model.safetensors").stat().st_size
    for folder in (registry / LM, shipped.REGISTRY / LM):
        files = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
        assert files == {"agent.json", "lm/config.json", "lm/model.safetensors"}  # no backbone/, no encoder
        tensors = load_file(folder / "lm" / "model.safetensors")
        assert tensors and all(k.startswith("head.") for k in tensors)  # frozen mode: only the head trained
        assert {t.dtype for t in tensors.values()} <= {torch.float16, torch.float32}
        assert sum((folder / f).stat().st_size for f in files) < 0.02 * encoder_bytes  # 0.7 MB of 90 MB
        assert json.loads((folder / "lm" / "config.json").read_text())["encoder"] == "all-MiniLM-L6-v2"
    agent = shipped.load(LM, registry)  # load_encoder: local files only, no network
    assert agent.network.config.mode == "frozen"
    assert shipped.frozen_fingerprint(agent) == shipped.entry(LM, registry)["encoder"]["fingerprint"]


def one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


def test_damage_a_missing_or_extra_key_and_stray_files_fail_in_one_line(registry, tmp_path):
    scratch = tmp_path / "registry"
    shutil.copytree(registry, scratch)
    weights = scratch / MLP / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(RunFileError) as err:
        shipped.load(MLP, scratch)
    assert one_line(err).startswith(f"{weights}: damaged: its size or sha256 differs from the one manifest.json")
    assert "git checkout -- lmag_core/policies" in one_line(err)

    def ship_tensors(path, tensors):  # a wrong export whose manifest agrees with its files
        save_file(tensors, path)
        manifest = json.loads((scratch / "manifest.json").read_text())
        name = path.relative_to(scratch).parts
        name = "/".join(name[:3])
        manifest["policies"][name]["files"] = shipped.file_records(scratch / name)
        (scratch / "manifest.json").write_text(json.dumps(manifest))

    tensors = load_file(registry / MLP / "model.safetensors")
    ship_tensors(weights, {k: v for k, v in tensors.items() if k != "net.0.weight"})
    with pytest.raises(RunFileError) as err:
        shipped.load(MLP, scratch)
    assert one_line(err).startswith(f"{weights}: lacks net.0.weight, which the agent's config needs; ship the agent")
    lm_weights = scratch / LM / "lm" / "model.safetensors"
    head = load_file(lm_weights)
    ship_tensors(lm_weights, {**head, "embeddings.word_embeddings.weight": torch.zeros(2, 2, dtype=torch.float16)})
    with pytest.raises(RunFileError) as err:
        shipped.load(LM, scratch)
    assert one_line(err).startswith(f"{lm_weights}: holds embeddings.word_embeddings.weight, which the agent's "
                                    "config does not have")
    ship_tensors(lm_weights, head)
    assert shipped.load(LM, scratch).kind == "lm"
    (scratch / LM / "notes.txt").write_text("x")
    with pytest.raises(RunFileError, match="notes.txt: is not one of the files manifest.json lists for"):
        shipped.load(LM, scratch)
    with pytest.raises(UnknownPolicyError) as err:
        shipped.resolve("florida-1982/RF2/mlp", scratch)
    assert one_line(err) == ("unknown shipped policy 'florida-1982/RF2/mlp'; shipped: florida-1982/RF1/lm, "
                             "florida-1982/RF1/mlp (or give a baseline name, an agent folder or a run folder)")


def test_names_full_mode_and_the_size_budget_are_refused_before_anything_is_written(registry, sources, tmp_path):
    before = {p: p.stat().st_mtime_ns for p in registry.rglob("*")}
    for name, message in [("zaragoza-1995/RF1/mlp", "does not say what the agent was trained on"),
                          ("florida-1982/RF1/lm-x", "must start with the agent's kind 'mlp'"),
                          ("florida-1982/RF1", "must be <site>/<reward>/<agent>"),
                          (MLP, "is shipped already; add --replace")]:
        with pytest.raises(ShippingError, match=message):
            shipping.ship(sources[MLP], name, registry=registry)
    with pytest.raises(ShippingError) as err:
        shipping.ship(sources[MLP], "florida-1982/RF1/mlp-2", registry=registry, budget=1_000_000)
    text = one_line(err)
    assert "would make" in text and "MB over its 1 MB budget" in text
    over = float(text.split("MB, ")[1].split(" MB over")[0])
    assert over == pytest.approx((shipped.total_bytes(registry) + 291_000 - 1_000_000) / 1e6, abs=0.02)
    full = make_agent(DQNConfig(agent="lm", lm={"mode": "full", "pooling": "cls"}), 9).save(tmp_path / "full")
    with pytest.raises(ShippingError, match="trained in 'full' mode, so every weight of its encoder") as err:
        shipping.ship(full, "florida-1982/RF1/lm-full", config=DQNConfig(agent="lm"), registry=registry)
    assert "copy the encoder (46 MB in float16); ship a run trained with --mode frozen or --mode top-k" in one_line(err)
    assert {p: p.stat().st_mtime_ns for p in registry.rglob("*")} == before  # nothing written, nothing left over


def test_the_package_registry_is_within_budget_and_lists_every_file():
    manifest = shipped.read_manifest()
    assert {MLP, LM} <= set(shipped.names())
    total = shipped.total_bytes()
    assert total <= shipped.SIZE_BUDGET_BYTES == 20_000_000
    assert total == manifest["policy_bytes"] + shipped.manifest_path().stat().st_size  # no unlisted file
    for name in shipped.names():
        assert shipped.verify(name) == shipped.REGISTRY / name


def test_load_policy_and_the_cli_know_shipped_names(capsys):
    assert {MLP, LM} <= set(policy_names())
    assert load_policy(MLP).name == MLP and load_policy(MLP, name="mine").name == "mine"
    listed = re.escape(f"shipped: {', '.join(shipped.names())} (")  # every shipped name, sorted, in one line
    with pytest.raises(UnknownPolicyError, match=listed):
        load_policy("florida-1982/RF9/mlp")
    assert main(["evaluate", "--policy", MLP]) == 0
    row = shipped.entry(MLP)["results"]
    out = capsys.readouterr().out
    assert f"| {MLP} | {row['n_kg_ha']:.1f} ± 0.0 | {row['irrigation_mm']:.1f} ± 0.0 | {row['yield_kg_ha']:.1f} ± 0.0" in out
    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", "--policy", "florida-1982/RF9/mlp"])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and "\n" not in err
    assert err.startswith("lmag evaluate: error: unknown shipped policy 'florida-1982/RF9/mlp'; shipped: ")


@pytest.mark.parametrize("name", shipped.names())
def test_every_shipped_policy_reproduces_its_results_row(name):
    expected = shipped.entry(name)["results"]
    row = shipping.reproduce(name)
    assert row["steps"] == expected["steps"]
    for key in ("n_kg_ha", "irrigation_mm", "yield_kg_ha", "leaching_kg_ha", "return"):
        assert row[key] == pytest.approx(expected[key], rel=1e-6, abs=1e-9), key
