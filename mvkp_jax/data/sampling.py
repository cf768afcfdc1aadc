"""Deterministic batch sampling: the batch of a step is a pure function of (seed, step).

One permutation per epoch, drawn from ``(seed, epoch)``, so a resumed run sees exactly the
batches an uninterrupted one would, with no iterator state to checkpoint beyond the step.
"""

from __future__ import annotations

from typing import Mapping, Protocol, Sequence

import numpy as np


class Dataset(Protocol):
    """What training needs of a data source."""

    def __len__(self) -> int: ...

    def batch(self, indices: Sequence[int]) -> dict[str, np.ndarray]: ...


def indices_for_step(num_items: int, step: int, batch_size: int, *, seed: int = 0
                     ) -> np.ndarray:
    """Item indices (batch_size,) of batch ``step`` over ``num_items`` items."""
    if num_items < 1:
        raise ValueError("cannot sample batches from an empty dataset")
    epochs, offsets = np.divmod(np.arange(step * batch_size, (step + 1) * batch_size),
                                num_items)
    perms = {int(e): np.random.default_rng([seed, int(e)]).permutation(num_items)
             for e in np.unique(epochs)}
    return np.array([perms[int(e)][o] for e, o in zip(epochs, offsets)], dtype=np.int64)


class ConcatDataset:
    """Several datasets with the same batch keys seen as one (e.g. real-like + clean renders).

    Keys that only some parts have are dropped from the batches.
    """

    def __init__(self, parts: Sequence[Dataset]):
        self.parts = [p for p in parts if len(p)]
        if not self.parts:
            raise ValueError("ConcatDataset needs at least one non-empty dataset")
        self.offsets = np.cumsum([0] + [len(p) for p in self.parts])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def batch(self, indices: Sequence[int]) -> dict[str, np.ndarray]:
        indices = np.asarray(indices, dtype=np.int64)
        part = np.searchsorted(self.offsets, indices, side="right") - 1
        pieces, order = [], []
        for p in np.unique(part):
            sel = np.flatnonzero(part == p)
            pieces.append(self.parts[p].batch(indices[sel] - self.offsets[p]))
            order.append(sel)
        keys = set.intersection(*(set(b) for b in pieces))
        inverse = np.argsort(np.concatenate(order))
        return {k: np.concatenate([b[k] for b in pieces])[inverse] for k in keys}


class ArrayDataset:
    """A dataset held as a dict of arrays with a common leading axis."""

    def __init__(self, arrays: Mapping[str, np.ndarray]):
        lengths = {k: len(v) for k, v in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"arrays disagree on their length: {lengths}")
        self.arrays = dict(arrays)

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))

    def batch(self, indices: Sequence[int]) -> dict[str, np.ndarray]:
        idx = np.asarray(indices, dtype=np.int64)
        return {k: v[idx] for k, v in self.arrays.items()}


class SubsetDataset:
    """The items ``indices`` of ``dataset`` (e.g. only the pose-labelled ones)."""

    def __init__(self, dataset: Dataset, indices: Sequence[int]):
        self.dataset = dataset
        self.indices = np.asarray(indices, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.indices)

    def batch(self, indices: Sequence[int]) -> dict[str, np.ndarray]:
        return self.dataset.batch(self.indices[np.asarray(indices, dtype=np.int64)])
