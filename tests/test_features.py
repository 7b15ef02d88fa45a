"""The features stage: BEV raster geometry, token shapes, determinism, and a tiny random V-JEPA 2 over the images."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from clear_data.features.bev import CHANNELS, BevConfig, SceneView, patchify, rasterize, unpatchify
from clear_data.features.table import read_features
from clear_data.maps.api import MapCache
from clear_data.tables import Dataset
from pipelines.cli import main as cli
from pipelines.features import FeaturesConfig, run

TINY_VJEPA2 = dict(crop_size=32, frames_per_clip=4, patch_size=16, tubelet_size=2, hidden_size=32, num_hidden_layers=2,
                   num_attention_heads=4, mlp_ratio=2.0, pred_hidden_size=16, pred_num_attention_heads=2,
                   pred_num_hidden_layers=1, num_pooler_layers=1)


def _copy(dataset: Dataset, tmp_path: Path) -> Dataset:
    shutil.copytree(dataset.root, tmp_path / "ds")
    return Dataset(tmp_path / "ds")


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / "features").rglob("*.parquet"))}


def test_bev_raster_puts_things_where_they_are(world_dataset):
    config = BevConfig()
    location = world_dataset.read("scenes", columns=["map_location"])["map_location"][0].as_py()
    world = MapCache(world_dataset).get(location)
    lane = next(i for i, b in enumerate(world.lanes.baseline) if b is not None and b.length > 40)
    line = world.lanes.baseline[lane]
    p0, p1 = np.asarray(line.interpolate(10).coords)[0], np.asarray(line.interpolate(11).coords)[0]
    heading = float(np.arctan2(*(p1 - p0)[::-1]))
    ego = np.array([p0[0], p0[1], heading])
    ahead = ego[:2] + 20.0 * np.array([np.cos(heading), np.sin(heading)])  # a car 20 m ahead, same heading
    view = SceneView(ego, [str(world.blocks.ids[world.lanes.block[lane]])], np.array([[*ahead, heading, 4.0, 2.0]]),
                     ["vehicle"], [np.array([[*(ego[:2] - 5.0 * (p1 - p0)), heading, 4.0, 2.0]])], [], [])
    raster = rasterize(view, world, config)
    h, w = config.shape
    assert raster.shape == (len(CHANNELS), h, w) and raster.dtype == np.uint8
    ego_row, ego_col = int(config.x_range[1] / config.resolution), int(config.y_range[1] / config.resolution)
    car_row = int((config.x_range[1] - 20.0) / config.resolution)
    channel = {name: raster[i] for i, name in enumerate(CHANNELS)}
    assert channel["vehicles"][car_row, ego_col] == 255  # ahead = up, centred
    assert channel["vehicles"][car_row, ego_col + 3] == 0 and channel["vehicles"][car_row + 4, ego_col] == 0
    assert channel["drivable"][ego_row, ego_col] == 255 and channel["route"][ego_row, ego_col] == 255
    assert channel["history"][ego_row + 5, ego_col] > 0  # the past box, 5 m behind
    assert not channel["red_light"].any() and not channel["vulnerable"].any()
    tokens = patchify(raster, config.patch)
    assert tokens.shape == (config.num_tokens, config.token_dim) and np.array_equal(unpatchify(tokens, config), raster)


def test_bev_stage_shapes_schema_and_byte_identical_reruns(world_dataset, tmp_path):
    dataset = _copy(world_dataset, tmp_path)
    summary = run(FeaturesConfig(dataset.root, progress=False))
    assert summary.exit_code == 0 and summary.shape == (64, 576)
    table = dataset.read("features")  # validated against schemas/features.toml
    scenes = dataset.read("scenes", columns=["scene_token", "frame_tokens"])
    assert sorted(table["scene_token"].to_pylist()) == sorted(scenes["scene_token"].to_pylist())
    assert set(table["encoder"].to_pylist()) == {"bev"} and table["input_frames"][0].as_py()  # 4 frames drawn
    log = table["log_name"][0].as_py()
    grids = read_features(dataset, "bev", "synthetic", log)
    grid = next(iter(grids.values()))
    assert grid.shape == (64, 576) and grid.dtype == np.float16 and 0 <= grid.min() and grid.max() <= 1
    first = _tree(dataset.root)
    for path in (dataset.root / "features").rglob("*.parquet"):
        path.unlink()
    shutil.rmtree(dataset.root / "_markers" / "features_bev")
    run(FeaturesConfig(dataset.root, progress=False))
    assert _tree(dataset.root) == first


@pytest.fixture(scope="module")
def tiny_vjepa2(tmp_path_factory) -> Path:
    import torch
    from transformers import VJEPA2Config, VJEPA2Model

    torch.manual_seed(0)
    directory = tmp_path_factory.mktemp("vjepa2")
    VJEPA2Model(VJEPA2Config(**TINY_VJEPA2)).save_pretrained(directory)
    return directory


def test_vjepa2_features_of_the_front_camera_clip(image_dataset, tiny_vjepa2, tmp_path):
    dataset = _copy(image_dataset, tmp_path)
    assert run(FeaturesConfig(dataset.root, "vjepa2", tiny_vjepa2, progress=False)).exit_code == 0
    table = dataset.read("features")
    assert table["num_tokens"][0].as_py() == 2 * 2 * 2 and table["token_dim"][0].as_py() == 32  # (4/2)·(32/16)²
    first = _tree(dataset.root)
    shutil.rmtree(dataset.root / "_markers" / "features_vjepa2")
    for path in (dataset.root / "features").rglob("*.parquet"):
        path.unlink()
    run(FeaturesConfig(dataset.root, "vjepa2", tiny_vjepa2, progress=False))
    assert _tree(dataset.root) == first  # frozen, deterministic

    # the same clip encoded by hand gives the stored tokens
    from clear_data.features.clips import ClipReader, ClipSpec
    from clear_models.features.vjepa2 import VJepa2Encoder

    row = table.slice(0, 1).to_pylist()[0]
    reader = ClipReader(dataset, "synthetic", row["log_name"], ClipSpec())
    scenes = dataset.read_shard("scenes", row["log_name"], {"split": "synthetic"},
                                columns=["scene_token", "frame_tokens", "num_history_frames"])
    clip = next(c for c in reader.scene_clips(scenes) if c.scene_token == row["scene_token"])
    assert clip.frame_tokens == row["input_frames"]
    tokens = VJepa2Encoder(tiny_vjepa2).encode(reader.clip(clip)[None])[0]
    np.testing.assert_allclose(tokens.astype(np.float32), np.array(row["tokens"], np.float32), atol=2e-3)


def test_vjepa2_names_a_missing_image_and_pools(image_dataset, tiny_vjepa2, tmp_path, capsys):
    dataset = _copy(image_dataset, tmp_path)
    cameras = dataset.read("cameras").to_pylist()
    victim = next(r for r in cameras if r["camera"] == "CAM_F0" and r["image_exists"])
    # the table says it exists but the file is gone (deleted after ingest): the scenes that read it fail, named
    Path(victim["image_path"]).rename(victim["image_path"] + ".gone")
    try:
        code = cli(["features", "--dataset", str(dataset.root), "--encoder", "vjepa2", "--checkpoint", str(tiny_vjepa2),
                    "--pool", "1,1,1"])
    finally:
        Path(victim["image_path"] + ".gone").rename(victim["image_path"])
    assert code == 1
    failures = dataset.read("failures").to_pylist()
    assert failures and all(victim["image_path"] in f["error"] and "CAM_F0" in f["error"] for f in failures)
    table = dataset.read("features")
    assert table.num_rows + len(failures) == dataset.read("scenes").num_rows
    assert set(table["num_tokens"].to_pylist()) == {1}
    assert "scenes failed" in capsys.readouterr().out


def test_flags_are_checked(world_dataset, tmp_path):
    assert cli(["features", "--dataset", str(world_dataset.root), "--encoder", "vjepa2"]) == 2
    assert cli(["features", "--dataset", str(world_dataset.root), "--checkpoint", str(tmp_path)]) == 2
