"""The LM Q-network's cache of frozen-encoder outputs: a bounded LRU store of tensors keyed by token ids.

In 'top-k' and 'frozen' mode (:mod:`lmag_core.agents.lm_qnetwork`) the frozen part of the encoder gives one
state the same features every time, so they are computed once (when acting) and served to every replayed
update from here.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np
import torch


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
