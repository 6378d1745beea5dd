"""Padded training batches from an alfred-prep `examples` table.

Needs pyarrow and numpy; torch only for `torch_batches`. Usage:

    from alfred_prep_loader import ExampleBatches
    for b in ExampleBatches("out/fixture", batch_size=64, split="train", shuffle=True):
        b["tokens"]      # float32 [B, N, 5]: sin theta, cos theta, sin phi, w, h
        b["class_ids"]   # int64 [B, N]: vocabulary ids (info.json "classes"), 0 = padding/unknown
        b["views"]       # int64 [B, N]: panorama view 0..7
        b["mask"]        # bool [B, N]: True where a token is real
        b["goal"]        # float32 [B, 2]: goal_sin, goal_cos (the target)
        b["instruction"], b["next_instruction"]  # lists of B strings (L_k, L_k+1 or None)

N is the most tokens of a row in the batch (or `max_tokens`, keeping each
row's first tokens). Rows come in table order unless `shuffle` is set (a
seeded permutation per epoch: call `set_epoch`).
"""

from __future__ import annotations

import json
import os
from typing import Iterator, Optional

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds

COLUMNS = [
    "split",
    "task_id",
    "repeat_idx",
    "t",
    "instruction",
    "next_instruction",
    "goal_sin",
    "goal_cos",
    "goal_dist",
    "token_vec",
    "token_class_id",
    "token_view",
]


def read_info(out_dir: str) -> dict:
    """The dataset's info.json (counts, class vocabulary, token statistics)."""
    with open(os.path.join(out_dir, "info.json"), encoding="utf-8") as f:
        return json.load(f)


def _padded(lists: pa.ListArray, width: int, inner: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """A list column as a [B, width(, inner)] array and its mask."""
    offsets = lists.offsets.to_numpy()
    offsets = offsets - offsets[0]
    values = lists.flatten()
    if inner > 1:
        values = values.flatten()
    values = values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
    if inner > 1:
        values = values.reshape(-1, inner)
    lengths = np.diff(offsets)
    b = len(lengths)
    shape = (b, width, inner) if inner > 1 else (b, width)
    out = np.zeros(shape, dtype=dtype)
    mask = np.zeros((b, width), dtype=bool)
    for i in range(b):
        n = min(int(lengths[i]), width)
        start = int(offsets[i])
        out[i, :n] = values[start : start + n]
        mask[i, :n] = True
    return out, mask


class ExampleBatches:
    """Iterates padded numpy batches of an `examples` table."""

    def __init__(
        self,
        out_dir: str,
        batch_size: int = 32,
        split: Optional[str] = None,
        max_tokens: Optional[int] = None,
        shuffle: bool = False,
        seed: int = 0,
    ):
        path = os.path.join(out_dir, "examples")
        if not os.path.isdir(path):
            raise FileNotFoundError(
                f"{path}: no examples table (run `alfred-prep labels --panoramas OUT/panoramas`)"
            )
        dataset = ds.dataset(path, format="parquet")
        flt = pc.field("split") == split if split is not None else None
        self.table = dataset.to_table(columns=COLUMNS, filter=flt)
        self.batch_size = batch_size
        self.max_tokens = max_tokens
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return (self.table.num_rows + self.batch_size - 1) // self.batch_size

    def __iter__(self) -> Iterator[dict]:
        n = self.table.num_rows
        order = np.arange(n)
        if self.shuffle:
            order = np.random.default_rng(self.seed + self.epoch).permutation(n)
        for start in range(0, n, self.batch_size):
            rows = self.table.take(pa.array(order[start : start + self.batch_size]))
            yield self._batch(rows)

    def _batch(self, rows: pa.Table) -> dict:
        vec = rows.column("token_vec").combine_chunks()
        ids = rows.column("token_class_id").combine_chunks()
        views = rows.column("token_view").combine_chunks()
        lengths = np.diff(vec.offsets.to_numpy())
        width = int(lengths.max()) if len(lengths) else 0
        if self.max_tokens is not None:
            width = min(width, self.max_tokens)
        tokens, mask = _padded(vec, width, 5, np.float32)
        class_ids, _ = _padded(ids, width, 1, np.int64)
        view_ids, _ = _padded(views, width, 1, np.int64)
        goal = np.stack(
            [
                rows.column("goal_sin").to_numpy().astype(np.float32),
                rows.column("goal_cos").to_numpy().astype(np.float32),
            ],
            axis=1,
        )
        return {
            "tokens": tokens,
            "class_ids": class_ids,
            "views": view_ids,
            "mask": mask,
            "goal": goal,
            "goal_dist": rows.column("goal_dist").to_numpy(zero_copy_only=False).astype(np.float32),
            "instruction": rows.column("instruction").to_pylist(),
            "next_instruction": rows.column("next_instruction").to_pylist(),
            "task_id": rows.column("task_id").to_pylist(),
            "t": rows.column("t").to_numpy(),
        }


def torch_batches(batches: ExampleBatches) -> Iterator[dict]:
    """The same batches with the arrays as torch tensors."""
    import torch  # optional

    for b in batches:
        yield {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in b.items()}
