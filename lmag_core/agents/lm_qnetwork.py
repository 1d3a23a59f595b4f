"""A DQN Q-function whose body is a pretrained language model reading the state as text.

``LMQNetwork`` = encoder (e.g. all-MiniLM-L6-v2, DistilBERT) + head ``pooled -> 512 -> 256 -> 25`` (ReLU,
built by ``mlp_layers`` like the MLP agent's network).
Pooling: ``flatten`` (the paper: all 27 token vectors concatenated, head input 27 * hidden), ``cls`` (the
[CLS] vector) or ``mean`` (masked mean, for variable-length descriptive text).

Training modes (``LMQNetworkConfig.mode``), chosen for CPUs:

* ``full``: end-to-end fine-tuning of embeddings, all layers and head (the paper).
* ``top-k``: embeddings and the lower ``n_layers - top_k`` layers are frozen; their output hidden states are
  cached (an LRU cache keyed by the token-id sequence), so an update runs only the top k layers and the head.
* ``frozen``: the whole encoder is frozen and the head's input (the pooled final hidden states) is cached;
  only the head trains.

With ``cls`` pooling the last layer computes only the [CLS] position (``run_layer_first_token``): the same
Q-values for about a fifth of that layer's work.

The encoder's dropout is off (a deterministic Q); in ``top-k`` and ``frozen`` mode the frozen part also runs
in eval mode, so cached and uncached forwards agree. ``features``/``q_from_features`` expose the cached path,
e.g. for a replay buffer that stores features instead of token ids. The cache is
:class:`~lmag_core.agents.feature_cache.FeatureCache`.

DQN's online and target networks are ``net = LMQNetwork(config)`` and ``target = net.make_target()``. They
never share a trainable parameter. In ``top-k``/``frozen`` mode they *do* share the frozen part (embeddings,
lower layers) and its feature cache, to halve memory: those parameters never change, so sharing cannot move
the TD target; the target's trainable layers and head are separate copies, changed only by
``target.load_state_dict(net.state_dict())``.

A checkpoint (``save_pretrained``) is a folder with ``config.json`` (this module's config, version-stamped;
loading rejects unknown keys but drops ``RETIRED`` ones at their defaults), ``backbone/config.json`` (the
encoder's Hugging Face config, so loading needs no original weights) and ``model.safetensors`` (all
weights). A *compact* checkpoint (what a shipped policy carries, ``lmag_core.policies.shipped``) holds only
``config.json`` and the trained tensors in float16: its frozen part is the encoder ``config.encoder`` names,
loaded from the user's own copy.
"""

from __future__ import annotations

import contextlib
import copy
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from lmag_core.agents.feature_cache import FeatureCache
from lmag_core.agents.lm_models import (
    MINILM,
    Backbone,
    drop_pooler,
    layer_mask,
    load_encoder,
    run_layer,
    run_layer_first_token,
)
from lmag_core.agents.mlp import mlp_layers
from lmag_core.config import JSONConfig

# The one list of each choice of LMQNetworkConfig (mode, pooling); the training config and CLI import them.
MODES = ("full", "top-k", "frozen")
POOLINGS = ("flatten", "cls", "mean")
FROZEN_DTYPES = ("float32", "bfloat16")
# The fields a user sets and no recipe chooses (tests/test_config_fields.py: every field is a recipe's, a
# grid's, the agent's or one of these)
USER_KNOBS = (
    "encoder",  # which language model reads the state (lmag train --encoder; the ablations' random MiniLM)
    "top_k",  # how many top layers 'top-k' mode trains (--top-k)
    "hidden_sizes",  # the head's layers: the paper's 512-256 unless the user tries another
    "n_actions",  # the head's outputs: lmag's 25 actions (lmag_core.env.actions), for a network used on its own
)
SET_BY_AGENT = ("seq_len", "seed", "dueling")  # make_agent sets these from the site and the training config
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

    # options no longer offered, at the defaults they had: a stored config may hold them (JSONConfig.from_saved)
    RETIRED = {"token_dim": 16, "backbone_dropout": False, "input_norm": False, "input_norm_scale": "dimension"}

    encoder: str = MINILM  # encoder name or local folder, resolved by load_encoder
    mode: str = "full"  # MODES: 'full' fine-tuning, 'top-k' (top_k layers + head train), 'frozen' (head only)
    top_k: int = 1  # trainable top layers in 'top-k' mode
    pooling: str = "flatten"  # POOLINGS: 'flatten' (paper: all token vectors concatenated), 'cls' or 'mean'
    seq_len: int = 27  # token count the flatten head expects ([CLS] + 25 values + [SEP] for Florida)
    hidden_sizes: tuple[int, ...] = (512, 256)  # head layers after pooling (paper: 512, 256)
    n_actions: int = 25  # discrete actions (5 N doses x 5 irrigation amounts)
    dueling: bool = False  # head ends in value + advantage streams (set from the training config's `dueling`)
    seed: int = 0  # seeds the head (and the random-distilbert encoder)
    cache_size: int = 10_000  # cached states; MiniLM: 41 kB each (top-k, frozen+flatten), 1.5 kB pooled
    # the frozen part's matmuls ('top-k', 'frozen'): 'bfloat16' under CPU autocast, 3x faster on bf16 units,
    # features off by ~2 % of their state-driven spread (docs/text_and_lm.md); the trained part stays float32
    frozen_dtype: str = "float32"

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.frozen_dtype not in FROZEN_DTYPES:
            raise ValueError(f"frozen_dtype must be one of {FROZEN_DTYPES}, got {self.frozen_dtype!r}")
        if self.pooling not in POOLINGS:
            raise ValueError(f"pooling must be one of {POOLINGS}, got {self.pooling!r}")
        for name in ("top_k", "seq_len", "n_actions", "cache_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if any(h < 1 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive, got {self.hidden_sizes}")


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
        for module in (*self.embeddings.modules(), *self.lower.modules(), *self.upper.modules()):
            if isinstance(module, nn.Dropout):
                module.p = 0.0  # a deterministic Q: acting and the TD target read the same network
        if self.frozen_cached:
            self.embeddings.requires_grad_(False)
            self.lower.requires_grad_(False)
        pooled = config.seq_len * self.hidden_size if config.pooling == "flatten" else self.hidden_size
        self.head = mlp_layers(pooled, config.hidden_sizes, config.n_actions, config.seed, config.dueling)  # "head.*"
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
        if self.config.pooling == "flatten":
            self._check_flatten_length(hidden.shape[1])
            return hidden.reshape(hidden.shape[0], -1)
        if self.config.pooling == "cls":
            return hidden[:, 0]
        weights = mask.to(hidden.dtype).unsqueeze(-1)
        return (hidden * weights).sum(1) / weights.sum(1).clamp(min=1.0)

    def head_input(self, input_ids, attention_mask=None, use_cache: bool = True) -> torch.Tensor:
        """The pooled vectors (N, pooled size) the head reads; the cache serves frozen layers."""
        ids, mask = self._inputs(input_ids, attention_mask)
        if self.config.pooling == "flatten":  # fail before any encoder work
            self._check_flatten_length(ids.shape[1])
        if self.config.mode == "frozen":  # nothing trains before the head: cache its pooled input
            return self._cached(ids, mask, use_cache, self._frozen_head_input)
        return self._upper_pool(self.features(ids, mask, use_cache=use_cache), mask)

    def q_values(self, input_ids, attention_mask=None, use_cache: bool = True) -> torch.Tensor:
        """Q-values (N, n_actions) of token ids (N, length) or (length,); the cache serves frozen layers."""
        return self.head(self.head_input(input_ids, attention_mask, use_cache))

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
        (buffers as they are), and no encoder config; ``config.encoder``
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
        config = LMQNetworkConfig.from_saved(json.loads((directory / CONFIG_FILE).read_text()))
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


def _long_tensor(values, device: torch.device) -> torch.Tensor:
    """An int64 tensor on ``device`` from a tensor, array or nested list."""
    values = values if torch.is_tensor(values) else np.asarray(values)
    return torch.as_tensor(values, dtype=torch.long, device=device)
