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


# roles of the 3-log test world (sorted logs; log 2's ego stands still all along, so it is only the test log):
# each network's own logs, validation shared with contrastive (a test world has few logs)
TEST_ROLES = {"generative": [0], "cognitive": [0], "contrastive": [1], "validation": [1], "test": [2]}


def split_logs(dataset, roles: dict[str, list[int]] | None = None) -> None:
    """A splits table written by the real job: role → indices into the dataset's sorted logs (roles may share)."""
    import json

    from clear_data.navsim.stage import log_shards
    from pipelines.split import SplitConfig, run

    logs = sorted(log_shards(dataset))
    lines = ["allow_shared = true", "[logs]"] + [f"{role} = {json.dumps([logs[i] for i in rows])}"
                                                 for role, rows in (roles or TEST_ROLES).items()]
    config = dataset.root.parent / "split.toml"
    config.write_text("\n".join(lines) + "\n")
    run(SplitConfig(dataset.root, config))


def commit_vocabulary(dataset, vocab, speed0, size: int) -> None:
    """A vocabulary table of ``size`` entries, committed as the vocabulary job commits it."""
    from clear_data.trajectory.maneuvers import ManeuverConfig
    from clear_data.trajectory.tables import VOCABULARY, vocabulary_shard, vocabulary_table

    writer = dataset.begin(VOCABULARY.name, vocabulary_shard(size))
    writer.write("vocabulary", vocabulary_table(vocab, speed0, ManeuverConfig())[0], {"size": str(size)}, "vocabulary")
    writer.commit({"config": f"test vocabulary {size}"}, {"size": size})


@pytest.fixture(scope="session")
def pipeline_dataset(world_dataset, tmp_path_factory):
    """``world_dataset`` after every stage through the real jobs: a split (``TEST_ROLES``), both metric
    caches, a 16-entry vocabulary, positives (P = 4), PCA and pools on a small grid — a dataset with every table."""
    import shutil

    from clear_data.pools.schemes import SchemeGrid
    from clear_data.tables import Dataset
    from pipelines import metric_cache, pca, pools, positives, vocabulary

    root = tmp_path_factory.mktemp("pipeline") / "ds"
    shutil.copytree(world_dataset.root, root)
    split_logs(Dataset(root))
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
    split_logs(Dataset(root))
    return Dataset(root)


@pytest.fixture(scope="module")
def one_thread():
    """torch on one thread for a module (tiny models: threads cost more than they bring)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# -- helpers of the job tests (test_jobs.py, test_interrupts.py) ---------------------------------
POOLS_GRID = "[grid]\nalphas = [0.0, 1.0]\nsizes = [4]\n"  # the pools of ``pipeline_dataset``


def copy_dataset(dataset, parent: Path, name: str):
    import shutil

    from clear_data.tables import Dataset

    shutil.copytree(dataset.root, parent / name)
    return Dataset(parent / name)


def table_files(dataset) -> set[str]:
    """Every parquet file under the table folders of the dataset (all but ``_staging``, ``_markers``, ``models``)."""
    return {str(p.relative_to(dataset.root)) for p in dataset.root.rglob("*.parquet")
            if p.relative_to(dataset.root).parts[0] not in ("_staging", "_markers", "models")}


def committed_files(dataset) -> set[str]:
    return {str(p.relative_to(dataset.root)) for paths in dataset.committed().values() for p in paths}


def stage_files(dataset, stage: str) -> dict[str, bytes]:
    return {f.path: (dataset.root / f.path).read_bytes() for m in dataset.markers(stage) for f in m.files}


# -- the pool job's datasets (test_pools.py, test_interrupts.py) --------------------------------
POOLS_TABLES = ("candidates", "schemes", "labels")
CACHED = {0: 3, 1: 2}  # log rank → scenes with a metric cache


def small_grid():
    from clear_data.pools import SchemeGrid

    return SchemeGrid(alphas=(0.0, 0.5, 1.0), sizes=(4, 8))


@pytest.fixture(scope="session")
def pools_base(world_dataset, tmp_path_factory):
    """(dataset, cached tokens, one uncached token of a cached log)."""
    from clear_data.maps.api import load_map_api
    from clear_data.navsim.stage import log_shards
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.cache.table import caches_to_table
    from clear_data.pdm.versions import EPDMS, PDMS
    from clear_data.trajectory.kinematic import sample_trajectories
    from clear_data.trajectory.maneuvers import ManeuverConfig
    from clear_data.trajectory.tables import VOCABULARY, vocabulary_table
    from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary
    from pipelines import pca, positives
    from pipelines.metric_cache import cache_inputs

    dataset = copy_dataset(world_dataset, tmp_path_factory.mktemp("pools"), "ds")
    shards = log_shards(dataset)
    splits = {log: split for log, (split, _) in shards.items()}
    logs = sorted(splits)
    cached, spare = [], None
    for rank, count in CACHED.items():
        log = logs[rank]
        tokens = sorted(r["scene_token"] for r in dataset.read_shard("scenes", log, {"split": splits[log]},
                                                                      columns=["scene_token"]).to_pylist())
        spare = spare or tokens[count]
        scenes = log_scene_inputs(dataset, splits[log], log, set(tokens[:count]))
        maps = {s.map_location: load_map_api(dataset, s.map_location) for s in scenes}
        for version in (PDMS, EPDMS):  # a partial cache, committed as the metric-cache job commits its shards
            caches = [version.build_cache(s, maps[s.map_location])[0] for s in scenes]
            writer = dataset.begin(version.cache_table, log)
            writer.write(version.cache_table, caches_to_table(caches, version.cache_table), {"split": splits[log]})
            writer.commit(cache_inputs(dataset, version, log, shards[log][1]))
        cached += tokens[:count]
    split_logs(dataset)
    pca.run(pca.PcaConfig(dataset.root, n_components=4))
    sample = sample_trajectories(2000, seed=3)
    vocab = build_vocabulary(sample.poses, KMeansConfig(size=64, seed=0, max_iter=10))
    writer = dataset.begin(VOCABULARY.name, "k64")
    writer.write("vocabulary", vocabulary_table(vocab, sample.speed0, ManeuverConfig())[0], {"size": "64"}, "vocabulary")
    writer.commit({"config": "kinematic sample"}, {"size": 64})
    positives.run(positives.PositivesConfig(dataset.root, max_positives=8, progress=False, logs=frozenset(logs[r] for r in CACHED)))
    return dataset, tuple(sorted(cached)), spare


def scenes_in(tokens) -> str:
    return "scene_token IN (" + ", ".join(f"'{t}'" for t in tokens) + ")"


def pools_config(root, tokens, **kw):
    from pipelines.pools import PoolsConfig

    kw.setdefault("grid", small_grid())
    kw.setdefault("scenes_per_file", 2)
    return PoolsConfig.from_toml(root, scenes=scenes_in(tokens), progress=False, **kw)


def pools_files(dataset) -> dict[str, bytes]:
    """Every committed pools output file (parquet) by relative path, as the markers list them."""
    files = [dataset.root / f.path for m in dataset.markers("pools_drift-pca") for f in m.files]
    return {str(p.relative_to(dataset.root)): p.read_bytes() for p in files}


def pools_globbed(dataset) -> dict[str, bytes]:
    """Every pools file a reader of the table folders finds (``pl.scan_parquet("DATASET/candidates/**")``, …)."""
    folders = [dataset.root / t for t in POOLS_TABLES] + [dataset.root / "failures" / "stage=pools_drift-pca"]
    return {str(p.relative_to(dataset.root)): p.read_bytes() for folder in folders for p in sorted(folder.rglob("*.parquet"))}


@pytest.fixture(scope="session")
def pools_small(pools_base, tmp_path_factory):
    """A clean small-grid run over the cached scenes plus one uncached scene."""
    from pipelines.pools import run

    dataset, cached, spare = pools_base
    dataset = copy_dataset(dataset, tmp_path_factory.mktemp("small"), "ds")
    summary = run(pools_config(dataset.root, cached + (spare,)))
    return dataset, cached, spare, summary
