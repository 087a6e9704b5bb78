"""A resumable, shardable batch sampler: the data order is a pure function of (seed, step).

The stream of sample indices is the concatenation of epoch permutations
``perm_e = randperm(n, seed + e)``. Global step ``s`` takes stream positions
``[s * B * P, (s + 1) * B * P)`` (B = per-process batch, P = processes) and process ``r`` takes
its ``r``-th slice of B. Resuming at step ``s`` therefore needs no saved sampler state beyond
``s`` itself, and a killed run sees exactly the batches the uninterrupted run would have seen.
``tag_epochs=True`` yields ``index + n * epoch`` instead of ``index`` (a dataset that varies a
sample per epoch, the feature cache's augmented copies, decodes it), still a function of the step.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class StreamBatchSampler(Sampler[list[int]]):
    """Yields the index batches of steps ``start_step .. end_step - 1`` for process ``rank``."""

    def __init__(self, n: int, batch_size: int, seed: int, start_step: int, end_step: int,
                 rank: int = 0, world_size: int = 1, tag_epochs: bool = False) -> None:
        if n <= 0:
            raise ValueError("the training split is empty")
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.start_step, self.end_step = start_step, end_step
        self.rank, self.world_size = rank, world_size
        self.tag_epochs = tag_epochs
        self._perm_epoch = -1
        self._perm = torch.empty(0, dtype=torch.long)

    def __len__(self) -> int:
        return max(self.end_step - self.start_step, 0)

    def _epoch_perm(self, epoch: int) -> torch.Tensor:
        if epoch != self._perm_epoch:
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            self._perm, self._perm_epoch = torch.randperm(self.n, generator=g), epoch
        return self._perm

    def indices(self, start: int, count: int) -> list[int]:
        """``count`` stream indices from stream position ``start``."""
        out: list[int] = []
        pos = start
        while len(out) < count:
            epoch, off = divmod(pos, self.n)
            take = min(count - len(out), self.n - off)
            idx = self._epoch_perm(epoch)[off:off + take]
            out += (idx + self.n * epoch if self.tag_epochs else idx).tolist()
            pos += take
        return out

    def batch_for_step(self, step: int) -> list[int]:
        start = (step * self.world_size + self.rank) * self.batch_size
        return self.indices(start, self.batch_size)

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start_step, self.end_step):
            yield self.batch_for_step(step)
