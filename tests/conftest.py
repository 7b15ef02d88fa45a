"""Shared fixtures. Anything under ../shared is optional: tests that need it skip cleanly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SET_A = SHARED / "conformance" / "set_a"
SET_C = SHARED / "conformance" / "set_c"


@pytest.fixture(scope="session")
def set_a() -> Path:
    if not (SET_A / "expected.parquet").is_file():
        pytest.skip("../shared/conformance/set_a not available")
    return SET_A


def assert_same_scores(ours, expected, where: str, atol: float = 1e-9) -> None:
    """Every value equals the official one — to float rounding (``atol``; the sub-scores are products and
    ratios of the same operands) and NaN where it is NaN. Names the first positions that differ."""
    a, b = np.asarray(ours, dtype=float), np.asarray(expected, dtype=float)
    assert a.shape == b.shape, (where, a.shape, b.shape)
    bad = ~np.isclose(a, b, rtol=0, atol=atol, equal_nan=True)
    assert not bad.any(), f"{where}: {int(bad.sum())} of {bad.size} differ, first at {np.flatnonzero(bad)[:10].tolist()}"


def _ingested(root: Path, out: Path):
    """``root``'s navsim_logs and maps ingested into ``out``."""
    from clear_data.tables import Dataset
    from pipelines.ingest import IngestConfig, run

    summary = run(IngestConfig(root / "navsim_logs", root / "maps", out, progress=False))
    assert summary.exit_code == 0, summary.render()
    return Dataset(out)


@pytest.fixture(scope="session")
def set_c() -> Path:
    if not (SET_C / "expected_portable.parquet").is_file():
        pytest.skip("../shared/conformance/set_c not available")
    return SET_C


@pytest.fixture(scope="session")
def set_a_dataset(set_a, tmp_path_factory):
    """The conformance logs and maps ingested once per test session."""
    return _ingested(set_a, tmp_path_factory.mktemp("set_a_dataset"))


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> Path:
    """A small synthetic NAVSIM-format world (real GeoPackage maps + log pickles)."""
    from pipelines.synth import SynthConfig, run

    out = tmp_path_factory.mktemp("world")
    run(SynthConfig(out=out, logs=3, seed=7, images=False))
    return out


@pytest.fixture(scope="session")
def image_world(tmp_path_factory) -> Path:
    """Two short logs with small front-camera JPEGs where their ``cams`` entries point (NAVSIM layout)."""
    from pipelines.synth import SynthConfig, run

    out = tmp_path_factory.mktemp("image_world")
    run(SynthConfig(out=out, logs=2, seed=3, frames=16, image_size=(160, 96)))
    return out


@pytest.fixture(scope="session")
def image_dataset(image_world, tmp_path_factory):
    return _ingested(image_world, tmp_path_factory.mktemp("image_dataset"))


@pytest.fixture(scope="session")
def world_dataset(world, tmp_path_factory):
    return _ingested(world, tmp_path_factory.mktemp("world_dataset"))


def commit_metric_cache(dataset, version, log: str, caches) -> None:
    """A (partial) metric cache of one log, committed as the metric-cache job commits its shards."""
    from clear_data.navsim.stage import log_shards
    from clear_data.pdm.cache.table import caches_to_table
    from pipelines.metric_cache import cache_inputs

    split, location = log_shards(dataset)[log]
    writer = dataset.begin(version.cache_table, log)
    writer.write(version.cache_table, caches_to_table(caches, version.cache_table), {"split": split})
    writer.commit(cache_inputs(dataset, version, log, location))


def commit_vocabulary(dataset, vocab, speed0, size: int) -> None:
    """A vocabulary table of ``size`` entries, committed as the vocabulary job commits it."""
    from clear_data.trajectory.maneuvers import ManeuverConfig
    from clear_data.trajectory.tables import VOCABULARY, vocabulary_shard, vocabulary_table

    writer = dataset.begin(VOCABULARY.name, vocabulary_shard(size))
    writer.write("vocabulary", vocabulary_table(vocab, speed0, ManeuverConfig())[0], {"size": str(size)}, "vocabulary")
    writer.commit({"config": f"test vocabulary {size}"}, {"size": size})


@pytest.fixture(scope="session")
def pipeline_dataset(world_dataset, tmp_path_factory):
    """``world_dataset`` after every stage through the real jobs: both metric caches, a 16-entry
    vocabulary, positives (P = 4), PCA and pools on a small grid — a dataset with every table."""
    import shutil

    from clear_data.pools.schemes import SchemeGrid
    from clear_data.tables import Dataset
    from pipelines import metric_cache, pca, pools, positives, vocabulary

    root = tmp_path_factory.mktemp("pipeline") / "ds"
    shutil.copytree(world_dataset.root, root)
    for version in ("pdms", "epdms"):
        metric_cache.run(metric_cache.MetricCacheConfig(root, version, progress=False))
    vocabulary.run(vocabulary.VocabularyConfig(root, size=16, max_iter=10))
    positives.run(positives.PositivesConfig(root, max_positives=4, progress=False))
    pca.run(pca.PcaConfig(root, n_components=4))
    config = pools.PoolsConfig.from_toml(root, grid=SchemeGrid(alphas=(0.0, 1.0), sizes=(4,)), metric="both", progress=False)
    assert pools.run(config).exit_code == 0
    return Dataset(root)


@pytest.fixture(scope="session")
def model_dataset(pipeline_dataset, tmp_path_factory):
    """``pipeline_dataset`` plus bev features, a tiny VAE and a tiny decoder trained by the real jobs
    (``models/vae/default``, ``models/decoder/default``)."""
    import shutil

    from clear_data.tables import Dataset
    from pipelines.cli import main
    from pipelines.features import FeaturesConfig
    from pipelines.features import run as features

    root = tmp_path_factory.mktemp("models") / "ds"
    shutil.copytree(pipeline_dataset.root, root)
    assert features(FeaturesConfig(root, progress=False)).exit_code == 0
    tiny = ["--dataset", str(root), "--preset", "tiny", "--batch-size", "8", "--epochs", "2"]
    assert main(["train", "vae", *tiny]) == 0
    assert main(["train", "decoder", *tiny]) == 0
    return Dataset(root)


@pytest.fixture(scope="session")
def qa_dataset(world_dataset, tmp_path_factory):
    """``world_dataset`` plus the grounded QA table (the real job)."""
    import shutil

    from clear_data.tables import Dataset
    from pipelines.qa import QaJobConfig, run

    root = tmp_path_factory.mktemp("qa") / "ds"
    shutil.copytree(world_dataset.root, root)
    summary = run(QaJobConfig(root, progress=False))
    assert summary.exit_code == 0, summary.render()
    return Dataset(root)


@pytest.fixture(scope="module")
def one_thread():
    """torch on one thread for a module (tiny models: threads cost more than they bring)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
