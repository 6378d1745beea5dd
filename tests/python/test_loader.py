"""Checks schemas/alfred_prep_loader.py, and the dataset card through
Hugging Face `datasets` when it is installed, on an alfred-prep output
folder: python3 tests/python/test_loader.py OUT [--require-datasets]."""

import os
import sys

import numpy as np
import pyarrow.dataset as ds

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "schemas"))
from alfred_prep_loader import ExampleBatches, read_info  # noqa: E402


def check_loader(out):
    table = ds.dataset(os.path.join(out, "examples")).to_table()
    rows = table.to_pylist()
    info = read_info(out)
    ids = set(info["classes"]["ids"].values())
    seen = 0
    for b in ExampleBatches(out, batch_size=7):
        n = len(b["instruction"])
        assert b["tokens"].shape[:2] == b["mask"].shape == b["class_ids"].shape == b["views"].shape
        assert b["tokens"].dtype == np.float32 and b["tokens"].shape[2] == 5
        assert b["goal"].shape == (n, 2)
        for i in range(n):
            r = rows[seen + i]
            k = len(r["token_vec"])
            assert b["mask"][i].sum() == k, (b["mask"][i].sum(), k)
            assert b["instruction"][i] == r["instruction"]
            assert b["next_instruction"][i] == r["next_instruction"]
            assert np.allclose(b["tokens"][i, :k], np.array(r["token_vec"], dtype=np.float32).reshape(k, 5))
            assert (b["tokens"][i, k:] == 0).all() and (b["class_ids"][i, k:] == 0).all()
            assert list(b["class_ids"][i, :k]) == r["token_class_id"]
            assert list(b["views"][i, :k]) == r["token_view"]
            assert all(c in ids for c in r["token_class_id"])
            assert np.isclose(b["goal"][i, 0], r["goal_sin"]) and np.isclose(b["goal"][i, 1], r["goal_cos"])
        seen += n
    assert seen == len(rows) == info["tables"]["examples"]["rows"]

    # A split filter, a token cap and a seeded shuffle.
    split = rows[0]["split"]
    want = sum(1 for r in rows if r["split"] == split)
    got = sum(len(b["instruction"]) for b in ExampleBatches(out, batch_size=16, split=split))
    assert got == want, (got, want)
    for b in ExampleBatches(out, batch_size=16, max_tokens=4):
        assert b["tokens"].shape[1] <= 4
    a = [b["t"].tolist() for b in ExampleBatches(out, batch_size=16, shuffle=True, seed=3)]
    c = [b["t"].tolist() for b in ExampleBatches(out, batch_size=16, shuffle=True, seed=3)]
    assert a == c
    print(f"loader: {seen} examples in padded batches match the table")


def check_datasets(out, required):
    try:
        import datasets
    except ImportError:
        if required:
            raise
        print("datasets not installed: the dataset-card check did not run")
        return
    os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
    info = read_info(out)
    # Each ALFRED split is the Hugging Face split of its name, and holds
    # that split's rows alone.
    per_split = info["tables"]["examples"]["rows_per_split"]
    everything = datasets.load_dataset(out)
    assert sorted(everything.keys()) == sorted(per_split), (everything, per_split)
    for split, rows in per_split.items():
        d = datasets.load_dataset(out, split=split)
        assert d.num_rows == rows, (split, d.num_rows, rows)
        assert set(d["split"]) == {split}, (split, set(d["split"]))
    if "train" not in per_split:
        # No train episodes (the fixture): asking for train is an error,
        # never the validation rows.
        try:
            d = datasets.load_dataset(out, split="train")
        except ValueError:
            pass
        else:
            raise AssertionError(f"split=train gave {d.num_rows} rows of {set(d['split'])}")
    for name, t in info["tables"].items():
        for split, rows in t["rows_per_split"].items():
            d = datasets.load_dataset(out, name, split=split)
            assert d.num_rows == rows, (name, split, d.num_rows, rows)
            assert set(d["split"]) == {split}, (name, split)
            assert d.column_names == t["columns"], (name, d.column_names)
    print(f"datasets: every table of the card loads, split by split ({', '.join(info['tables'])})")


if __name__ == "__main__":
    out = sys.argv[1]
    check_loader(out)
    check_datasets(out, "--require-datasets" in sys.argv)
