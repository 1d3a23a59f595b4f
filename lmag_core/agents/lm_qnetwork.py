"""A DQN Q-function whose body is a pretrained language model reading the state as text.

``LMQNetwork`` = encoder (e.g. all-MiniLM-L6-v2, DistilBERT) + head ``pooled -> 512 -> 256 -> 25`` (ReLU,
built by ``mlp_layers`` like the MLP agent's network).
Pooling: ``flatten`` (the paper: all 27 token vectors concatenated, head input 27 * hidden), ``cls`` (the
[CLS] vector), ``mean`` (masked mean, for variable-length descriptive text) or ``project`` (each token vector
projected to ``token_dim`` by one trained linear layer shared by all positions, then concatenated: flatten's
one-slot-per-variable layout at a fraction of its width).

Training modes (``LMQNetworkConfig.mode``), chosen for CPUs:

* ``full``: end-to-end fine-tuning of embeddings, all layers and head (the paper).
* ``top-k``: embeddings and the lower ``n_layers - top_k`` layers are frozen; their output hidden states are
  cached (an LRU cache keyed by the token-id sequence), so an update runs only the top k layers and the head.
* ``frozen``: the whole encoder is frozen and the head's input (the pooled final hidden states) is cached;
  only the head trains.

With ``cls`` pooling the last layer computes only the [CLS] position (``run_layer_first_token``): the same
Q-values for about a fifth of that layer's work.

In ``top-k`` and ``frozen`` mode the frozen part runs in eval mode (no dropout) so cached and uncached
forwards agree; ``features``/``q_from_features`` expose the cached path, e.g. for a replay buffer that stores
features instead of token ids.

DQN's online and target networks are ``net = LMQNetwork(config)`` and ``target = net.make_target()``. They
never share a trainable parameter. In ``top-k``/``frozen`` mode they *do* share the frozen part (embeddings,
lower layers) and its feature cache, to halve memory: those parameters never change, so sharing cannot move
the TD target; the target's trainable layers and head are separate copies, changed only by
``target.load_state_dict(net.state_dict())``.

A checkpoint (``save_pretrained``) is a folder with ``config.json`` (this module's config, version-stamped;
loading rejects unknown keys), ``backbone/config.json`` (the encoder's Hugging Face config, so loading needs
no original weights) and ``model.safetensors`` (all weights). A *compact* checkpoint (what a shipped policy
carries, ``lmag_core.policies.shipped``) holds only ``config.json`` and the trained tensors in float16: its frozen part
is the encoder ``config.encoder`` names, loaded from the user's own copy.
"""

from __future__ import annotations

import contextlib
import copy
import json
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from lmag_core.agents.lm_models import (
    MINILM,
    Backbone,
    drop_pooler,
    layer_mask,
    load_encoder,
    run_layer,
    run_layer_first_token,
)
from lmag_core.agents.mlp import Standardise, mlp_layers
from lmag_core.config import JSONConfig

# The one list of each choice of LMQNetworkConfig (mode, pooling); the training config and CLI import them.
MODES = ("full", "top-k", "frozen")
POOLINGS = ("flatten", "cls", "mean", "project")
INPUT_NORM_SCALES = ("dimension", "global")  # input_norm: each dimension by its own std, or all by one
FROZEN_DTYPES = ("float32", "bfloat16")
PER_TOKEN = ("flatten", "project")  # poolings that keep one slot per token: the text's length is fixed
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
BACKBONE_DIR = "backbone"


@dataclass
class LMQNetworkConfig(JSONConfig):
    """Settings of an LM Q-network; defaults are the paper's architecture on the offline MiniLM.

    The one LM settings dataclass: passed to ``LMQNetwork`` directly, and nested in the training config
    (``DQNConfig.lm``), where the agent sets ``seq_len`` from the site's soil layers and ``seed`` from the
    run's seed.
    """

    encoder: str = MINILM  # encoder name or local folder, resolved by load_encoder
    mode: str = "full"  # MODES: 'full' fine-tuning, 'top-k' (top_k layers + head train), 'frozen' (head only)
    top_k: int = 1  # trainable top layers in 'top-k' mode
    pooling: str = "flatten"  # POOLINGS: 'flatten' (paper: all token vectors concatenated), 'cls' or 'mean'
    seq_len: int = 27  # token count the flatten head expects ([CLS] + 25 values + [SEP] for Florida)
    token_dim: int = 16  # 'project' pooling: each token's vector is projected to this many values
    hidden_sizes: tuple[int, ...] = (512, 256)  # head layers after pooling (paper: 512, 256)
    n_actions: int = 25  # discrete actions (5 N doses x 5 irrigation amounts)
    dueling: bool = False  # head ends in value + advantage streams (set from the training config's `dueling`)
    seed: int = 0  # seeds the head (and the random-distilbert encoder)
    backbone_dropout: bool = False  # keep the encoder's dropout in trainable layers (off: deterministic Q)
    cache_size: int = 10_000  # cached states; MiniLM: 41 kB each (top-k, frozen+flatten), 1.5 kB pooled
    # standardise each head input dimension with a mean and std fitted once on the first replayed states
    # (fit_input_norm): a frozen encoder's pooled vectors are mostly one common vector (florida, mean pooling:
    # 92 %), the state in small per-dimension changes (RMS ~0.06). Per dimension it sank earlier probes; the
    # 'global' scale, run on the LM recipe, was worse on both sites (docs/training.md, "The head's input, centred")
    input_norm: bool = False
    # 'global': centre each dimension but divide all by one std (the centred vectors' RMS), so the common
    # vector goes and the state's changes reach unit size without stretching a direction the first states
    # hardly moved (per dimension, such a direction is scaled up to 100x and can blow up on later states)
    input_norm_scale: str = "dimension"
    # the frozen part's arithmetic ('top-k', 'frozen'): 'bfloat16' runs its matmuls under CPU autocast, 3x
    # faster where the CPU has bf16 units, features off by ~2 % of their state-driven spread (docs/text_and_lm.md);
    # the cached features, the trained layers and the head stay float32
    frozen_dtype: str = "float32"

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.input_norm_scale not in INPUT_NORM_SCALES:
            raise ValueError(f"input_norm_scale must be one of {INPUT_NORM_SCALES}, got {self.input_norm_scale!r}")
        if self.frozen_dtype not in FROZEN_DTYPES:
            raise ValueError(f"frozen_dtype must be one of {FROZEN_DTYPES}, got {self.frozen_dtype!r}")
        if self.pooling not in POOLINGS:
            raise ValueError(f"pooling must be one of {POOLINGS}, got {self.pooling!r}")
        for name in ("top_k", "seq_len", "token_dim", "n_actions", "cache_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if any(h < 1 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive, got {self.hidden_sizes}")


class FeatureCache:
    """Bounded LRU cache of frozen-layer hidden states, keyed by the bytes of (token ids, attention mask).

    Rows of one sequence length live in one preallocated tensor, so a batch is gathered with a single
    ``index_select``; each sequence length has its own store of at most ``capacity`` rows.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._stores: dict[int, _LRUStore] = {}
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return sum(len(s.slots) for s in self._stores.values())

    def get(
        self, ids: np.ndarray, mask: np.ndarray, compute: Callable[[np.ndarray], torch.Tensor]
    ) -> torch.Tensor:
        """Features of every row of ``ids``; ``compute(row_indices)`` fills the misses in one batch."""
        length = ids.shape[1]
        keyed = np.ascontiguousarray(np.concatenate([ids, mask], axis=1).astype(np.int32))
        keys = [row.tobytes() for row in keyed]
        if len(set(keys)) > self.capacity:
            raise ValueError(
                f"a batch of {len(set(keys))} distinct states exceeds the cache size {self.capacity}"
            )
        store = self._stores.get(length)
        slots = [None] * len(keys) if store is None else store.touch(keys)
        missing: dict[bytes, int] = {}
        for i, (key, slot) in enumerate(zip(keys, slots, strict=True)):
            if slot is None and key not in missing:
                missing[key] = i
        self.misses += len(missing)
        self.hits += len(keys) - len(missing)
        if missing:
            rows = np.fromiter(missing.values(), dtype=np.int64)
            computed = compute(rows)
            if store is None:
                store = self._stores[length] = _LRUStore(self.capacity, computed.shape[1:], computed.dtype)
            new_slots = dict(zip(missing, store.insert(list(missing), computed), strict=True))
            slots = [new_slots[k] if s is None else s for k, s in zip(keys, slots, strict=True)]
        return store.data.index_select(0, torch.as_tensor(slots, dtype=torch.long))


class _LRUStore:
    """Rows of one shape in a growing tensor; ``slots`` maps key -> row, least recently used first."""

    def __init__(self, capacity: int, row_shape: torch.Size, dtype: torch.dtype) -> None:
        self.capacity = capacity
        self.slots: OrderedDict[bytes, int] = OrderedDict()
        self.data = torch.empty((min(capacity, 1024), *row_shape), dtype=dtype)

    def touch(self, keys: list[bytes]) -> list[int | None]:
        out = []
        for key in keys:
            slot = self.slots.get(key)
            if slot is not None:
                self.slots.move_to_end(key)
            out.append(slot)
        return out

    def insert(self, keys: list[bytes], rows: torch.Tensor) -> list[int]:
        slots = []
        for key in keys:
            if len(self.slots) < self.capacity:
                slot = len(self.slots)
                if slot >= self.data.shape[0]:
                    grown = min(self.capacity, 2 * self.data.shape[0])
                    self.data = torch.cat(
                        [self.data, self.data.new_empty((grown - self.data.shape[0], *self.data.shape[1:]))]
                    )
            else:
                _, slot = self.slots.popitem(last=False)  # evict the least recently used
            self.slots[key] = slot
            slots.append(slot)
        self.data[torch.as_tensor(slots, dtype=torch.long)] = rows.detach()
        return slots


class LMQNetwork(nn.Module):
    """Q(s, ·) for the 25 actions from token ids of the state text; see the module docstring.

    ``encoder_model`` passes an already loaded Hugging Face encoder; otherwise ``config.encoder`` is loaded.
    """

    def __init__(
        self, config: LMQNetworkConfig | None = None, encoder_model: nn.Module | None = None
    ) -> None:
        super().__init__()
        self.config = config = config or LMQNetworkConfig()
        model = encoder_model if encoder_model is not None else load_encoder(config.encoder, seed=config.seed)
        backbone = Backbone(model)
        self.backbone_config = model.config
        self.hidden_size = backbone.hidden_size
        self.vocab_size = backbone.vocab_size
        n = backbone.n_layers
        if config.mode == "top-k" and not 1 <= config.top_k <= n:
            raise ValueError(f"top_k must lie in 1..{n} for this {n}-layer encoder, got {config.top_k}")
        n_frozen = {"full": 0, "top-k": n - config.top_k, "frozen": n}[config.mode]
        self.embeddings = backbone.embeddings
        self.lower = nn.ModuleList(backbone.layers[:n_frozen])  # frozen unless mode='full'
        self.upper = nn.ModuleList(backbone.layers[n_frozen:])  # always trained
        if not config.backbone_dropout:
            for module in (*self.embeddings.modules(), *self.lower.modules(), *self.upper.modules()):
                if isinstance(module, nn.Dropout):
                    module.p = 0.0
        if self.frozen_cached:
            self.embeddings.requires_grad_(False)
            self.lower.requires_grad_(False)
        head_inputs = {"flatten": config.seq_len * self.hidden_size, "project": config.seq_len * config.token_dim}
        pooled = head_inputs.get(config.pooling, self.hidden_size)
        self.head = mlp_layers(pooled, config.hidden_sizes, config.n_actions, config.seed, config.dueling)  # "head.*"
        if config.pooling == "project":  # the projection is trained: it is the head's first layer
            self.head = nn.Sequential(TokenProjection(self.hidden_size, config.token_dim, config.seed), self.head)
        if config.input_norm:  # "head.0.mean"/"head.0.std", then the layers as "head.1.*"
            shape = (config.seq_len, self.hidden_size) if config.pooling == "project" else (pooled,)
            self.head = nn.Sequential(Standardise(shape), self.head)
        self.cache = FeatureCache(config.cache_size) if self.frozen_cached else None
        if self.frozen_cached:  # frozen parts never use dropout, so cached features stay valid
            self.embeddings.eval()
            self.lower.eval()
        self.train()

    @property
    def frozen_cached(self) -> bool:
        """True in 'top-k' and 'frozen' mode: embeddings and lower layers are frozen and cached."""
        return self.config.mode != "full"

    def train(self, mode: bool = True) -> LMQNetwork:
        """Set the trained part's mode; a frozen part stays in eval mode (set once, in ``__init__``).

        Acting switches to eval and back on every step, and walking the frozen encoder's ~100 modules twice
        for that cost 2 ms, more than a cached step's Q-values.
        """
        if not self.frozen_cached:
            return super().train(mode)
        self.training = mode
        self.upper.train(mode)
        self.head.train(mode)
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters an optimiser should update (upper layers and head; everything in 'full' mode)."""
        return [p for p in self.parameters() if p.requires_grad]

    # inputs ---------------------------------------------------------------------------------------------
    def _inputs(self, input_ids, attention_mask) -> tuple[torch.Tensor, torch.Tensor]:
        device = next(self.head.parameters()).device
        ids = _long_tensor(input_ids, device)
        if ids.dim() == 1:
            ids = ids[None]
        mask = torch.ones_like(ids) if attention_mask is None else _long_tensor(attention_mask, device)
        mask = mask.reshape(ids.shape)
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.vocab_size):
            raise ValueError(f"token ids must lie in 0..{self.vocab_size - 1} for this encoder")
        return ids, mask

    # forward paths --------------------------------------------------------------------------------------
    def _lower_forward(self, ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        hidden = self.embeddings(ids)
        attention = layer_mask(self.backbone_config, hidden, mask)
        for layer in self.lower:
            hidden = run_layer(layer, hidden, attention)
        return hidden

    def _cached(self, ids: torch.Tensor, mask: torch.Tensor, use_cache: bool, compute_rows) -> torch.Tensor:
        """``compute_rows(ids, mask)`` under no_grad, served from the feature cache when ``use_cache``."""
        if not use_cache:
            with self._frozen_arithmetic():
                return compute_rows(ids, mask).float()

        def compute(rows: np.ndarray) -> torch.Tensor:
            index = torch.as_tensor(rows, device=ids.device)
            with self._frozen_arithmetic():
                return compute_rows(ids[index], mask[index]).float().cpu()

        return self.cache.get(ids.cpu().numpy(), mask.cpu().numpy(), compute).to(ids.device)

    @contextlib.contextmanager
    def _frozen_arithmetic(self) -> Iterator[None]:
        """no_grad, and bfloat16 autocast when ``config.frozen_dtype`` asks for it."""
        with torch.no_grad(), torch.autocast(next(self.head.parameters()).device.type, dtype=torch.bfloat16,
                                             enabled=self.config.frozen_dtype == "bfloat16"):
            yield

    def _frozen_head_input(self, ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self._pool(self._lower_forward(ids, mask), mask)

    def features(self, input_ids, attention_mask=None, use_cache: bool = True) -> torch.Tensor:
        """Hidden states after the frozen part, shape (N, length, hidden); cached in 'top-k' mode.

        In 'full' mode nothing is frozen and this is the (differentiable) embedding output. In 'frozen' mode
        the cache holds the pooled head input instead (see ``q_values``), so this recomputes.
        """
        ids, mask = self._inputs(input_ids, attention_mask)
        if not self.frozen_cached:
            return self.embeddings(ids)
        return self._cached(ids, mask, use_cache and self.config.mode == "top-k", self._lower_forward)

    def q_from_features(self, features: torch.Tensor, attention_mask=None) -> torch.Tensor:
        """Q-values (N, n_actions) from the output of ``features``: top layers, pooling, head."""
        hidden = features
        mask = (
            torch.ones(hidden.shape[:2], dtype=torch.long, device=hidden.device)
            if attention_mask is None
            else torch.as_tensor(attention_mask, device=hidden.device).reshape(hidden.shape[:2])
        )
        return self.head(self._upper_pool(hidden, mask))

    def _upper_pool(self, hidden: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if self.upper:
            attention = layer_mask(self.backbone_config, hidden, mask)
            *inner, last = self.upper
            for layer in inner:
                hidden = run_layer(layer, hidden, attention)
            if self.config.pooling == "cls":  # only [CLS] leaves the last layer: compute just that row
                hidden = run_layer_first_token(last, hidden, attention)
            else:
                hidden = run_layer(last, hidden, attention)
        return self._pool(hidden, mask)

    def _check_flatten_length(self, length: int) -> None:
        if length != self.config.seq_len:
            raise ValueError(
                f"{self.config.pooling} pooling needs exactly {self.config.seq_len} tokens, got {length}; "
                "use the compact encoder or pooling='cls'/'mean' for variable-length text"
            )

    def _pool(self, hidden: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if self.config.pooling in PER_TOKEN:
            self._check_flatten_length(hidden.shape[1])
            # 'project' hands the head every token's vector: its first layer projects and concatenates them
            return hidden.reshape(hidden.shape[0], -1) if self.config.pooling == "flatten" else hidden
        if self.config.pooling == "cls":
            return hidden[:, 0]
        weights = mask.to(hidden.dtype).unsqueeze(-1)
        return (hidden * weights).sum(1) / weights.sum(1).clamp(min=1.0)

    def head_input(self, input_ids, attention_mask=None, use_cache: bool = True) -> torch.Tensor:
        """The pooled vectors (N, pooled size) the head reads; the cache serves frozen layers."""
        ids, mask = self._inputs(input_ids, attention_mask)
        if self.config.pooling in PER_TOKEN:  # fail before any encoder work
            self._check_flatten_length(ids.shape[1])
        if self.config.mode == "frozen":  # nothing trains before the head: cache its pooled input
            return self._cached(ids, mask, use_cache, self._frozen_head_input)
        return self._upper_pool(self.features(ids, mask, use_cache=use_cache), mask)

    def q_values(self, input_ids, attention_mask=None, use_cache: bool = True) -> torch.Tensor:
        """Q-values (N, n_actions) of token ids (N, length) or (length,); the cache serves frozen layers."""
        return self.head(self.head_input(input_ids, attention_mask, use_cache))

    def fit_input_norm(self, input_ids, attention_mask=None, batch: int = 512) -> None:
        """With ``input_norm``: fit the head's standardisation to the head inputs of these states (once,
        before the first update; the statistics are then fixed and saved with the head)."""
        if not self.config.input_norm:
            return
        ids, mask = self._inputs(input_ids, attention_mask)
        with torch.no_grad():
            pooled = torch.cat([self.head_input(ids[i:i + batch], mask[i:i + batch])
                                for i in range(0, len(ids), batch)])
        self.head[0].fit(pooled, per_dimension=self.config.input_norm_scale == "dimension")

    def forward(self, input_ids, attention_mask=None) -> torch.Tensor:
        return self.q_values(input_ids, attention_mask)

    # targets and checkpoints ----------------------------------------------------------------------------
    def make_target(self) -> LMQNetwork:
        """A target copy: own trainable layers and head; shares the frozen part and cache (see module doc)."""
        memo: dict[int, object] = {}
        if self.frozen_cached:
            memo = {
                id(self.embeddings): self.embeddings,
                id(self.lower): self.lower,
                id(self.cache): self.cache,
            }
        target = copy.deepcopy(self, memo)
        target.load_state_dict(self.state_dict())
        return target

    def trained_keys(self) -> list[str]:
        """State-dict names of what training changes: the upper layers and head ('top-k'), the head ('frozen').

        In 'full' mode that is every tensor, the encoder's embeddings included.
        """
        frozen = ("embeddings.", "lower.") if self.frozen_cached else ()
        return [k for k in self.state_dict() if not k.startswith(frozen)]

    def save_pretrained(self, directory: str | Path, compact: bool = False) -> Path:
        """Write config, encoder config and weights (safetensors) into ``directory``.

        ``compact`` (a shipped policy, :mod:`lmag_core.policies.shipped`): only ``trained_keys``, parameters in float16
        (buffers, e.g. the head's input statistics, as they are), and no encoder config; ``config.encoder``
        names the encoder, whose frozen part loading takes from the local copy. Refused in 'full' mode, where
        that compact copy would hold the whole encoder.
        """
        from lmag_core.agents.weights import save_weights

        directory = Path(directory)
        if compact and not self.frozen_cached:
            raise ValueError("a 'full'-mode network trained its whole encoder: a compact copy would be the "
                             "encoder itself; only 'top-k' and 'frozen' networks have a compact form")
        directory.mkdir(parents=True, exist_ok=True)
        (directory / CONFIG_FILE).write_text(json.dumps(self.config.to_dict(), indent=2) + "\n")
        state = self.state_dict()
        if compact:
            state = {k: state[k] for k in self.trained_keys()}
        else:
            self.backbone_config.save_pretrained(directory / BACKBONE_DIR)
        save_weights(state, directory / WEIGHTS_FILE, compact=compact, exact=dict(self.named_buffers()))
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path, compact: bool = False) -> LMQNetwork:
        """Load a ``save_pretrained`` folder offline: a full one without the original encoder weights, a
        ``compact`` one on the local copy of the encoder its config names (``load_encoder``).

        A compact file must hold exactly ``trained_keys``; one that lacks or adds a tensor raises
        :class:`~lmag_core.training.runs.RunFileError` naming it.
        """
        from safetensors.torch import load_file
        from transformers import AutoConfig, AutoModel

        from lmag_core.agents.weights import load_exactly

        directory = Path(directory)
        config = LMQNetworkConfig.from_dict(json.loads((directory / CONFIG_FILE).read_text()))
        if compact:
            if config.mode == "full":
                raise ValueError("config.json asks for mode 'full', which has no compact form")
            net = cls(config)
            load_exactly(net, directory / WEIGHTS_FILE, net.trained_keys(),
                         "ship the agent again (lmag ship --replace), or restore the folder from a copy")
            return net
        encoder_config = AutoConfig.from_pretrained(directory / BACKBONE_DIR, local_files_only=True)
        model = drop_pooler(AutoModel.from_config(encoder_config))
        net = cls(config, encoder_model=model)
        net.load_state_dict(load_file(directory / WEIGHTS_FILE), strict=True)
        return net


class TokenProjection(nn.Module):
    """(N, length, hidden) -> (N, length * dim): one linear map shared by every token, then concatenated."""

    def __init__(self, hidden: int, dim: int, seed: int) -> None:
        super().__init__()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + 1)  # not the MLP layers' draws
            self.project = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.project(x).flatten(1)


def _long_tensor(values, device: torch.device) -> torch.Tensor:
    """An int64 tensor on ``device`` from a tensor, array or nested list."""
    values = values if torch.is_tensor(values) else np.asarray(values)
    return torch.as_tensor(values, dtype=torch.long, device=device)
