"""Streaming loader: exactly-once across 2 ranks × 2 workers, seeded order, mid-epoch resume, a real training step."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest
import torch
from torch.utils.data import DataLoader

from clear_data.errors import SchemaError, ShapeError
from clear_models.data import POSITION_KEY, ParquetStream

ROW_GROUP = 25


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """5 files in 2 hive partitions, 25-row row groups: 35 row groups, 860 rows with ids 0..859."""
    root = tmp_path_factory.mktemp("shards")
    start = 0
    for f, rows in enumerate([150, 200, 160, 175, 175]):
        ids = np.arange(start, start + rows)
        table = pa.table({
            "id": pa.array(ids, type=pa.int64()),
            "x": pa.array([[float(i), -float(i)] for i in ids], type=pa.list_(pa.float32())),
            "name": pa.array([f"row{i}" for i in ids]),
        })
        part = root / f"part={'ab'[f % 2]}"
        part.mkdir(exist_ok=True)
        pq.write_table(table, part / f"shard{f}.parquet", row_group_size=ROW_GROUP)
        start += rows
    return root


N_ROWS = 860


def epoch_rows(stream: ParquetStream, workers: int, batch_size: int = 10) -> list[tuple[int, int, int]]:
    """(id, consumer, offset) of every row, in the order the DataLoader delivers them."""
    out = []
    for batch in DataLoader(stream, batch_size=batch_size, num_workers=workers):
        pos = batch[POSITION_KEY]
        out += list(zip(batch["id"].tolist(), pos[:, 0].tolist(), pos[:, 1].tolist()))
    return out


def test_every_row_once_across_two_ranks_and_two_workers(shards):
    rows = []
    for rank in range(2):
        stream = ParquetStream(shards, columns=["id"], seed=3, shuffle_buffer=32, rank=rank, world_size=2)
        got = epoch_rows(stream, workers=2)
        assert {c for _, c, _ in got} == {2 * rank, 2 * rank + 1}
        rows += got
    ids = [i for i, _, _ in rows]
    assert len(ids) == N_ROWS and sorted(ids) == list(range(N_ROWS))
    # consumers read whole, disjoint row groups (ids of one row group never split between consumers)
    starts = np.array([0, 150, 350, 510, 685])  # first id of each file
    owner = defaultdict(set)
    for i, c, _ in rows:
        f = int(np.searchsorted(starts, i, side="right")) - 1
        owner[(f, (i - starts[f]) // ROW_GROUP)].add(c)
    assert len(owner) == 35
    assert all(len(v) == 1 for v in owner.values())
    counts = np.bincount([c for _, c, _ in rows])
    assert counts.min() > 0.7 * counts.max()  # greedy dealing keeps consumers balanced


def test_same_seed_same_order_epochs_differ(shards):
    def run(seed, epoch):
        stream = ParquetStream(shards, columns=["id"], seed=seed, shuffle_buffer=64)
        stream.set_epoch(epoch)
        return [i for i, _, _ in epoch_rows(stream, workers=2)]

    first = run(7, 0)
    assert first == run(7, 0)
    assert first != list(range(N_ROWS))  # shuffled
    other_epoch = run(7, 1)
    assert other_epoch != first and sorted(other_epoch) == sorted(first)
    assert run(8, 0) != first


def test_resume_mid_epoch_without_repeats_or_gaps(shards):
    def stream():
        return ParquetStream(shards, columns=["id"], seed=5, shuffle_buffer=16, rank=0, world_size=2)

    full = epoch_rows(stream(), workers=2)
    per_consumer = defaultdict(list)
    for i, c, _ in full:
        per_consumer[c].append(i)

    first = stream()
    consumed = []
    for step, batch in enumerate(DataLoader(first, batch_size=10, num_workers=2)):
        first.record(batch)
        consumed += batch["id"].tolist()
        if step == 6:
            break  # the loader has prefetched more than it delivered; those rows must come again
    state = first.state_dict()
    assert sum(state["consumed"].values()) == len(consumed) == 70 and state["num_workers"] == 2

    resumed = stream()
    resumed.load_state_dict(state)
    rest = epoch_rows(resumed, workers=2)
    ids = consumed + [i for i, _, _ in rest]
    assert len(ids) == len(set(ids)) == len(full) and set(ids) == {i for i, _, _ in full}
    # each consumer continues exactly where it stopped, in the uninterrupted order
    for c, expected in per_consumer.items():
        before = [i for i in consumed if i in set(expected)]
        after = [i for i, cc, _ in rest if cc == c]
        assert before + after == expected

    wrong = stream()
    wrong.load_state_dict(state)
    with pytest.raises(ShapeError, match="2 workers"):
        next(iter(wrong))  # in-process = 1 worker
    wrong.set_epoch(1)  # a new epoch forgets the resume offsets
    assert len(list(wrong)) == len(full)


def test_projection_and_filter_pushdown(shards):
    stream = ParquetStream(shards, columns=["id", "part"], shuffle=False)
    row = next(iter(stream))
    assert set(row) == {"id", "part", POSITION_KEY} and row["part"] in ("a", "b")
    everything = len(stream.units)
    part_b = ParquetStream(shards, columns=["id"], filter=ds.field("part") == "b")
    assert all("part=b" in u.path for u in part_b.units) and len(part_b.units) < everything
    low = ParquetStream(shards, columns=["id", "x"], filter=ds.field("id") < 60)
    assert len(low.units) == 3  # row groups pruned by their statistics
    rows = list(low)
    assert sorted(int(r["id"]) for r in rows) == list(range(60))
    assert all(r["x"].shape == (2,) and r["x"][0] == r["id"] for r in rows)
    with pytest.raises(SchemaError):
        ParquetStream(shards, columns=["nope"])


def test_feeds_a_training_step(tmp_path):
    """Fit a small MLP from ego status to the (whitened) PCA coefficients of the expert future."""
    from clear_data.trajectory.kinematic import sample_trajectories
    from clear_data.trajectory.pca import fit_pca
    from clear_models.nn.pca_codec import PcaCodec

    sample = sample_trajectories(2000, seed=9)
    for f in range(2):
        part = slice(f * 1000, (f + 1) * 1000)
        vel = np.stack([sample.speed0[part], np.zeros(1000)], -1).astype(np.float32)
        acc = np.stack([sample.accel0[part], np.zeros(1000)], -1).astype(np.float32)
        table = pa.table({
            "ego_velocity": pa.array(vel.tolist(), type=pa.list_(pa.float32())),
            "ego_acceleration": pa.array(acc.tolist(), type=pa.list_(pa.float32())),
            "driving_command": pa.array(sample.command[part].tolist(), type=pa.list_(pa.int64())),
            "future_poses": pa.array(sample.poses[part].tolist(), type=pa.list_(pa.list_(pa.float64()))),
        })
        pq.write_table(table, tmp_path / f"scenes{f}.parquet", row_group_size=250)
    basis = fit_pca(sample.poses, n_components=6)
    codec = PcaCodec(basis)
    scale = torch.as_tensor(np.sqrt(basis.explained_variance), dtype=torch.float32)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny model: threads only add contention on a shared machine
    try:
        losses = _train(tmp_path, basis, codec, scale)
    finally:
        torch.set_num_threads(threads)
    steps_per_epoch = len(losses) // 3
    assert steps_per_epoch == 32  # ceil(2000 / 64): every row once per epoch
    # whitened targets: predicting their mean scores ≈ 1; ego status explains the longitudinal part
    first, last = np.mean(losses[:steps_per_epoch]), np.mean(losses[-steps_per_epoch:])
    assert last < 0.75 * first and last < 0.65


def _train(root, basis, codec, scale) -> list[float]:
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(8, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(),
                                torch.nn.Linear(64, basis.n_components))
    params = list(model.parameters())
    velocity = [torch.zeros_like(p) for p in params]  # SGD with momentum, by hand: torch.optim imports dynamo (seconds)
    stream = ParquetStream(root, seed=0, shuffle_buffer=256)
    losses = []
    for epoch in range(3):
        stream.set_epoch(epoch)
        for batch in DataLoader(stream, batch_size=64):
            status = torch.cat([batch["ego_velocity"], batch["ego_acceleration"], batch["driving_command"].float()], -1)  # (B, 8)
            status = status / torch.tensor([10.0, 1.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0])
            target = codec.encode(batch["future_poses"].float()) / scale  # (B, K) whitened
            loss = torch.nn.functional.mse_loss(model(status), target)
            model.zero_grad()
            loss.backward()
            with torch.no_grad():
                for p, v in zip(params, velocity):
                    v.mul_(0.9).add_(p.grad)
                    p.sub_(0.05 * v)
            stream.record(batch)
            losses.append(loss.item())
    return losses


def test_reads_a_declared_table(set_a_dataset):
    import pickle

    stream = ParquetStream.from_table(set_a_dataset, "scenes", columns=["scene_token", "future_poses", "split"],
                                      filter=ds.field("split") == "synthetic")
    stream = pickle.loads(pickle.dumps(stream))  # spawn-started workers receive a pickled copy
    rows = list(stream)
    assert len(rows) == 14 and len({r["scene_token"] for r in rows}) == 14
    assert all(r["future_poses"].shape == (8, 3) and r["future_poses"].dtype == np.float64 for r in rows)
