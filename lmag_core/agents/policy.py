"""Q-network agents (MLP and language model); each is a :class:`~lmag_core.env.policy.Policy`.

Every agent has:

* ``decide(obs) -> Decision``: the greedy amounts of one observation dict, with the 25 Q-values;
* ``q_values(obs) -> np.ndarray``: the 25 Q-values;
* ``reset()``: called at the start of a season (agents keep no state within a season);
* ``save(directory)`` / ``Agent.load(directory)``: ``agent.json`` plus safetensors weights, no pickles;
  ``save(directory, compact=True)`` writes the compact form a shipped policy carries (float16, and for an LM
  agent only what training changed; ``agent.json`` says ``"weights": "compact"``, see ``lmag_core.policies.shipped``).

For training, an agent also turns observations into fixed-size states (``preprocess``: scaled floats for
``mlp``, compact-text token ids for ``lm``), evaluates a network on a batch of states (``q_of``) and builds
its target network (``make_target``, a separate instance; see ``lmag_core.agents.lm_qnetwork`` for what an LM
target shares). Folders are loaded by name through :func:`lmag_core.policies.catalog.load_policy`.
"""

from __future__ import annotations

import contextlib
import json
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from lmag_core.agents.mlp import MLPQNetwork, StateScaler
from lmag_core.agents.weights import load_exactly, save_weights
from lmag_core.config import AGENT_FILE
from lmag_core.env.actions import decode
from lmag_core.env.policy import Decision
from lmag_core.errors import ConfigError, ModelNotAvailableError, RunFileError, damaged
from lmag_core.variables import STATE_VARIABLES, flat_names

MLP_WEIGHTS = "model.safetensors"
LM_DIR = "lm"
AGENT_FORMAT_VERSION = 1
AGENT_KINDS = ("mlp", "lm")
WEIGHT_FORMS = ("full", "compact")  # agent.json "weights": as trained (the default), or a shipped policy's


def split_batch(observations: dict) -> list[dict]:
    """A vector env's batched observation dict -> one observation dict per env."""
    n = len(next(iter(observations.values())))
    return [{k: v[i] for k, v in observations.items()} for i in range(n)]


# torch sums in another order when its thread count changes: agents act on one thread wherever a result must
# reproduce (shipped policies' rows, the tables, lmag evaluate)
ACTING_THREADS = 1


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Agents act on ``ACTING_THREADS`` torch threads inside; the count before is restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(ACTING_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Agent(ABC):
    """A Q-network agent; see the module docstring for the interface."""

    kind: str
    state_dtype: np.dtype
    network: nn.Module

    def __init__(self, n_layers: int) -> None:
        self.n_layers = int(n_layers)
        self.name = type(self).__name__
        self.state_names = flat_names(self.n_layers, STATE_VARIABLES)

    # states and Q-values ----------------------------------------------------------------------------
    @abstractmethod
    def preprocess_batch(self, observations: Sequence[dict]) -> np.ndarray:
        """States (N, state_size) of observation dicts."""

    def preprocess(self, obs: dict) -> np.ndarray:
        return self.preprocess_batch([obs])[0]

    @abstractmethod
    def q_of(self, network: nn.Module, states: torch.Tensor) -> torch.Tensor:
        """Q-values (N, 25) of ``network`` (the online or the target one) on preprocessed states."""

    @abstractmethod
    def make_target(self) -> nn.Module:
        """A separate target network with the online network's weights."""

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.network.parameters() if p.requires_grad]

    # snapshots: what a greedy evaluation in another process needs ------------------------------------
    def trained_keys(self) -> list[str]:
        """State-dict names of what training changes (the whole network; an LM's without its frozen part)."""
        return list(self.network.state_dict())

    def snapshot(self) -> dict[str, torch.Tensor]:
        """A copy of the trained tensors now: with :meth:`load_snapshot`, the same Q-values later or elsewhere."""
        state = self.network.state_dict()
        return {k: state[k].detach().clone() for k in self.trained_keys()}

    def load_snapshot(self, weights: dict[str, torch.Tensor]) -> None:
        """Take the trained tensors of :meth:`snapshot` (exactly those keys)."""
        missing = set(self.trained_keys()) ^ set(weights)
        if missing:
            raise ValueError(f"a snapshot of this agent holds exactly its trained tensors; these differ: "
                             f"{sorted(missing)[:5]}")
        self.network.load_state_dict(weights, strict=False)

    @abstractmethod
    def copy_with(self, weights: dict[str, torch.Tensor]) -> Agent:
        """A separate agent holding the snapshot ``weights`` (an LM's shares the frozen encoder, read-only)."""

    @property
    @abstractmethod
    def state_size(self) -> int:
        """Length of a preprocessed state."""

    def q_values_batch(self, states: np.ndarray) -> np.ndarray:
        self.network.eval()
        with torch.no_grad():
            q = self.q_of(self.network, torch.from_numpy(np.asarray(states)))
        self.network.train()
        return q.numpy()

    # the policy interface ---------------------------------------------------------------------------
    def q_values(self, obs: dict) -> np.ndarray:
        return self.q_values_batch(self.preprocess_batch([obs]))[0]

    def decide(self, obs: dict) -> Decision:
        """The greedy action's amounts, with the Q-values they came from."""
        q = self.q_values(obs)
        n, w = decode(int(np.argmax(q)))
        return Decision(n, w, self.name, q)

    def reset(self) -> None:
        """Agents keep no state within a season."""
        return None

    # persistence ------------------------------------------------------------------------------------
    def _meta(self) -> dict:
        return {"format_version": AGENT_FORMAT_VERSION, "agent": self.kind, "n_layers": self.n_layers}

    def save(self, directory: str | Path, compact: bool = False) -> Path:
        """Write ``agent.json`` and the weights into ``directory``; ``compact``: a shipped policy's form.

        A compact LM agent in 'full' mode is refused (ValueError): its compact form would be the encoder.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        meta = {**self._meta(), **({"weights": "compact"} if compact else {})}
        self._save_weights(directory, compact)
        (directory / AGENT_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        return directory

    @abstractmethod
    def _save_weights(self, directory: Path, compact: bool) -> None:
        """Write the weights (full or compact) into ``directory``."""

    @staticmethod
    def load(directory: str | Path) -> Agent:
        """The agent saved in ``directory`` (by ``save``).

        A missing or damaged ``agent.json`` or weights file raises :class:`~lmag_core.errors.RunFileError`
        naming the file.
        """
        directory = Path(directory)
        path = directory / AGENT_FILE
        todo = "save the agent again, or restore the folder from a copy"
        try:
            meta = json.loads(path.read_text())
            if not isinstance(meta, dict):
                raise ValueError("not a JSON object")
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise damaged(path, err, todo) from None
        version = meta.pop("format_version", None)
        if version != AGENT_FORMAT_VERSION:
            raise RunFileError(path, f"agent format version {version} is not supported", todo)
        kind = meta.pop("agent", None)
        if kind not in AGENT_KINDS:
            raise RunFileError(path, f"unknown agent kind {kind!r}; known: {', '.join(AGENT_KINDS)}", todo)
        form = meta.pop("weights", "full")
        if form not in WEIGHT_FORMS:
            raise RunFileError(path, f"unknown weights form {form!r}; known: {', '.join(WEIGHT_FORMS)}", todo)
        loader = MLPAgent._load if kind == "mlp" else LMAgent._load
        weights = directory / (MLP_WEIGHTS if kind == "mlp" else LM_DIR)
        try:
            return loader(directory, meta, form == "compact")
        except (RunFileError, ModelNotAvailableError):  # already name the file, or the encoder, and the fix
            raise
        except (KeyError, TypeError) as err:  # agent.json lacks a field or holds one of the wrong type
            raise damaged(path, err, todo) from None
        except Exception as err:  # what safetensors, torch or transformers raise for a torn or foreign file
            raise damaged(weights, err, todo) from None


class MLPAgent(Agent):
    """The paper's traditional agent: an MLP on the state scaled by the schema ranges."""

    kind = "mlp"
    state_dtype = np.dtype(np.float32)

    def __init__(self, n_layers: int, hidden_sizes: Sequence[int] = (256, 256, 256), seed: int = 0,
                 dueling: bool = False) -> None:
        super().__init__(n_layers)
        self.scaler = StateScaler(self.n_layers)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.seed, self.dueling = int(seed), bool(dueling)
        self.network = self._network()

    def _network(self) -> MLPQNetwork:
        return MLPQNetwork(self.scaler.size, self.hidden_sizes, seed=self.seed, dueling=self.dueling)

    @property
    def state_size(self) -> int:
        return self.scaler.size

    def preprocess_batch(self, observations: Sequence[dict]) -> np.ndarray:
        states = np.stack([self.scaler(obs) for obs in observations])
        if np.isnan(states).any():
            raise ConfigError("the MLP agent reads every variable and a value is missing (NaN): fill a missing "
                              "sensor with fill='mid' or fill='last' (lmag_core.env.play.MissingSensors)")
        return states

    def q_of(self, network: nn.Module, states: torch.Tensor) -> torch.Tensor:
        return network(states.float())

    def make_target(self) -> nn.Module:
        target = self._network()
        target.load_state_dict(self.network.state_dict())
        return target

    def copy_with(self, weights: dict[str, torch.Tensor]) -> MLPAgent:
        agent = MLPAgent(self.n_layers, self.hidden_sizes, self.seed, self.dueling)
        agent.load_snapshot(weights)
        return agent

    def _meta(self) -> dict:
        return {**super()._meta(), "hidden_sizes": list(self.hidden_sizes), "seed": self.seed, "dueling": self.dueling}

    def _save_weights(self, directory: Path, compact: bool) -> None:
        save_weights(self.network.state_dict(), directory / MLP_WEIGHTS, compact=compact)

    @classmethod
    def _load(cls, directory: Path, meta: dict, compact: bool = False) -> MLPAgent:
        from safetensors.torch import load_file

        known = {"n_layers", "hidden_sizes", "seed", "dueling"}
        if set(meta) - known:
            raise RunFileError(directory / AGENT_FILE, f"unknown keys {sorted(set(meta) - known)}")
        agent = cls(meta["n_layers"], meta["hidden_sizes"], meta["seed"], meta["dueling"])
        if compact:  # every tensor, float16 values into the float32 parameters
            load_exactly(agent.network, directory / MLP_WEIGHTS, agent.network.state_dict(),
                         "ship the agent again (lmag ship --replace), or restore the folder from a copy")
        else:
            agent.network.load_state_dict(load_file(directory / MLP_WEIGHTS), strict=True)
        return agent


class LMAgent(Agent):
    """A language model reading the state as compact text (normalised integers, one token each)."""

    kind = "lm"
    state_dtype = np.dtype(np.int64)

    def __init__(self, n_layers: int, lm_config=None, network: nn.Module | None = None) -> None:
        from lmag_core.agents.lm_qnetwork import LMQNetwork, LMQNetworkConfig
        from lmag_core.text import CompactEncoder

        super().__init__(n_layers)
        self.encoder = CompactEncoder(n_layers=self.n_layers)
        seq_len = len(self.state_names) + 2  # [CLS] + one token per value + [SEP]
        if network is None:
            config = lm_config or LMQNetworkConfig(seq_len=seq_len)
            if config.pooling == "flatten" and config.seq_len != seq_len:
                raise ValueError(
                    f"{config.pooling} pooling with {self.n_layers} soil layers needs seq_len={seq_len}, "
                    f"got {config.seq_len}"
                )
            network = LMQNetwork(config)
        self.network = network

    @property
    def state_size(self) -> int:
        return len(self.state_names) + 2

    def preprocess_batch(self, observations: Sequence[dict]) -> np.ndarray:
        ids, _ = self.encoder.encode_ids_batch(list(observations))
        return ids

    def q_of(self, network: nn.Module, states: torch.Tensor) -> torch.Tensor:
        # compact text has no padding; a [PAD] is a missing sensor's value (evaluation), masked out
        absent = states == self.encoder.table.pad_id
        return network.q_values(states, (~absent).long() if bool(absent.any()) else None)

    def make_target(self) -> nn.Module:
        return self.network.make_target()

    def trained_keys(self) -> list[str]:
        return self.network.trained_keys()

    def copy_with(self, weights: dict[str, torch.Tensor]) -> LMAgent:
        agent = LMAgent(self.n_layers, network=self.network.make_target())
        agent.load_snapshot(weights)
        return agent

    def _save_weights(self, directory: Path, compact: bool) -> None:
        self.network.save_pretrained(directory / LM_DIR, compact=compact)

    @classmethod
    def _load(cls, directory: Path, meta: dict, compact: bool = False) -> LMAgent:
        from lmag_core.agents.lm_qnetwork import LMQNetwork

        if set(meta) - {"n_layers"}:
            raise RunFileError(directory / AGENT_FILE, f"unknown keys {sorted(set(meta) - {'n_layers'})}")
        return cls(meta["n_layers"], network=LMQNetwork.from_pretrained(directory / LM_DIR, compact=compact))


def make_agent(config, n_layers: int) -> Agent:
    """The agent a :class:`~lmag_core.agents.dqn.DQNConfig` describes, for a site with ``n_layers`` soil layers."""
    if config.agent == "mlp":
        return MLPAgent(n_layers, config.mlp_hidden_sizes, seed=config.seed, dueling=config.dueling)
    lm = config.lm.replace(seq_len=len(flat_names(n_layers)) + 2, seed=config.seed, dueling=config.dueling)
    return LMAgent(n_layers, lm)
