"""Drive-JEPA as published: a V-JEPA 2 training checkpoint (.pt, target_encoder, module.backbone.*, fused qkv)
read by `features`, checked against a forward written here from V-JEPA 2's semantics on a non-square grid;
the drive-jepa preset (CAM_F0[28:-28] → 512 × 256, 2 frames); checkpoint hashes over every file."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from clear_data.errors import ConfigError
from clear_data.tables import Dataset
from pipelines.cli import main as cli

DIM, DEPTH, HEADS, HIDDEN, PATCH, TUBELET = 128, 2, 2, 256, 16, 2  # heads: dim // 64, as the loader infers


def _tiny_state(seed: int) -> dict[str, torch.Tensor]:
    """A random ViT in V-JEPA 2's training-checkpoint names (DDP prefix included)."""
    g = torch.Generator().manual_seed(seed)

    def r(*shape, scale=0.05):
        return torch.randn(*shape, generator=g) * scale

    state = {"patch_embed.proj.weight": r(DIM, 3, TUBELET, PATCH, PATCH), "patch_embed.proj.bias": r(DIM),
             "norm.weight": 1 + r(DIM), "norm.bias": r(DIM)}
    for i in range(DEPTH):
        state.update({f"blocks.{i}.norm1.weight": 1 + r(DIM), f"blocks.{i}.norm1.bias": r(DIM),
                      f"blocks.{i}.attn.qkv.weight": r(3 * DIM, DIM, scale=0.3), f"blocks.{i}.attn.qkv.bias": r(3 * DIM),
                      f"blocks.{i}.attn.proj.weight": r(DIM, DIM), f"blocks.{i}.attn.proj.bias": r(DIM),
                      f"blocks.{i}.norm2.weight": 1 + r(DIM), f"blocks.{i}.norm2.bias": r(DIM),
                      f"blocks.{i}.mlp.fc1.weight": r(HIDDEN, DIM), f"blocks.{i}.mlp.fc1.bias": r(HIDDEN),
                      f"blocks.{i}.mlp.fc2.weight": r(DIM, HIDDEN), f"blocks.{i}.mlp.fc2.bias": r(DIM)})
    return {f"module.backbone.{k}": v for k, v in state.items()}


@pytest.fixture(scope="module")
def drive_jepa_pt(tmp_path_factory) -> Path:
    """vitl_merge_3dataset_e50.pt's layout at a tiny size: encoder, predictor, target_encoder, opt, epoch."""
    path = tmp_path_factory.mktemp("drive_jepa") / "tiny_e50.pt"
    torch.save({"encoder": _tiny_state(1), "predictor": {"module.backbone.predictor_embed.weight": torch.zeros(4, DIM)},
                "target_encoder": _tiny_state(0), "opt": {"state": {}, "param_groups": []}, "scaler": None,
                "epoch": 50, "loss": 0.5, "batch_size": 8, "world_size": 1, "lr": 1e-4}, path)
    return path


# -- an independent forward: V-JEPA 2's semantics written out plainly (rotation matrices, explicit softmax) ------
def _rotation(positions: torch.Tensor, d: int) -> torch.Tensor:
    """(N, d, d) block-diagonal rotations: channel pair (2j, 2j+1) turns by position · 10000^(-j/(d/2))."""
    out = torch.zeros(len(positions), d, d, dtype=torch.float64)
    for j in range(d // 2):
        angle = positions.double() * 10000.0 ** (-j / (d / 2))
        c, s = torch.cos(angle), torch.sin(angle)
        out[:, 2 * j, 2 * j], out[:, 2 * j, 2 * j + 1] = c, -s
        out[:, 2 * j + 1, 2 * j], out[:, 2 * j + 1, 2 * j + 1] = s, c
    return out


def _reference(state: dict[str, torch.Tensor], clips: torch.Tensor, square_positions: bool = False) -> torch.Tensor:
    """(B, T, 3, H, W) → (B, N, D) in float64; ``square_positions`` reproduces a square-grid assumption (the bug)."""
    w = {k.removeprefix("module.backbone."): v.double() for k, v in state.items()}
    b, t, _, h, wd = clips.shape
    gt, gh, gw = t // TUBELET, h // PATCH, wd // PATCH
    x = clips.double().reshape(b, gt, TUBELET, 3, gh, PATCH, gw, PATCH)
    x = x.permute(0, 1, 4, 6, 3, 2, 5, 7).reshape(b, gt * gh * gw, 3 * TUBELET * PATCH * PATCH)  # patches, (c, t, y, x)
    x = x @ w["patch_embed.proj.weight"].reshape(DIM, -1).T + w["patch_embed.proj.bias"]
    ids = torch.arange(gt * gh * gw)
    side = gh if square_positions else gw
    frame, row, col = ids // (gh * gw), (ids % (gh * gw)) // side, ids % side
    d = DIM // HEADS
    s = 2 * ((d // 3) // 2)
    rot = [_rotation(p, s) for p in (frame, row, col)]

    def layer_norm(v, name):
        return torch.nn.functional.layer_norm(v, (DIM,), w[f"{name}.weight"], w[f"{name}.bias"], 1e-6)

    for i in range(DEPTH):
        p = f"blocks.{i}"
        y = layer_norm(x, f"{p}.norm1") @ w[f"{p}.attn.qkv.weight"].T + w[f"{p}.attn.qkv.bias"]  # (B, N, 3D)
        q, k, v = (y[..., j * DIM:(j + 1) * DIM].reshape(b, -1, HEADS, d).transpose(1, 2) for j in range(3))
        turned = []
        for m in (q, k):
            pieces = [torch.einsum("nij,bhnj->bhni", rot[a], m[..., a * s:(a + 1) * s]) for a in range(3)]
            turned.append(torch.cat([*pieces, m[..., 3 * s:]], -1))
        attn = torch.softmax(turned[0] @ turned[1].transpose(-1, -2) / math.sqrt(d), -1)
        o = (attn @ v).transpose(1, 2).reshape(b, -1, DIM)
        x = x + o @ w[f"{p}.attn.proj.weight"].T + w[f"{p}.attn.proj.bias"]
        z = layer_norm(x, f"{p}.norm2") @ w[f"{p}.mlp.fc1.weight"].T + w[f"{p}.mlp.fc1.bias"]
        z = 0.5 * z * (1 + torch.erf(z / math.sqrt(2)))  # exact GELU
        x = x + z @ w[f"{p}.mlp.fc2.weight"].T + w[f"{p}.mlp.fc2.bias"]
    return layer_norm(x, "norm")


def test_training_checkpoint_matches_the_reference_forward_on_a_256_by_512_grid(drive_jepa_pt):
    from clear_models.features.vjepa2 import VJepa2Encoder

    encoder = VJepa2Encoder(drive_jepa_pt, preprocess="drive-jepa")
    assert encoder.grid(2) == (1, 16, 32) and encoder.model.shape.heads == HEADS
    clips = np.random.default_rng(0).integers(0, 256, (2, 2, 1080 // 8, 1920 // 8, 3), dtype=np.uint8)
    x = encoder.preprocess(torch.from_numpy(clips))  # (B, 2, 3, 256, 512)
    assert x.shape == (2, 2, 3, 256, 512)
    state = torch.load(drive_jepa_pt, weights_only=True)["target_encoder"]
    expected = _reference(state, x)  # (B, 512, D)
    with torch.no_grad():
        got = encoder.model(x).double()
    assert got.shape == (2, 512, DIM)
    torch.testing.assert_close(got, expected, atol=2e-4, rtol=1e-4)
    wrong = _reference(state, x, square_positions=True)  # what a square-grid assumption would give
    assert (wrong - expected).abs().max() > 1e-2
    stored = encoder.encode(clips)  # float16, as the features table keeps it
    assert stored.dtype == np.float16 and np.allclose(stored, expected.numpy(), atol=2e-2)


def test_drive_jepa_preprocess_cuts_rows_and_keeps_the_width():
    from clear_models.features.vjepa2 import PRESETS, Preprocess

    spec = PRESETS["drive-jepa"]
    assert (spec.frames, spec.height, spec.width, spec.cut_rows) == (2, 256, 512, 28)
    frame = np.zeros((1, 1, 1080, 1920, 3), np.uint8)
    frame[:, :, :28] = 255  # the rows Drive-JEPA cuts off (the top 28) are white, the rest black
    frame[:, :, -28:] = 255
    frame[:, :, 28:-28, :8] = 255  # a white strip at the left edge survives: the full width is kept
    out = Preprocess(256, 512, mode="rows", cut_rows=28)(torch.from_numpy(frame))[0, 0]  # (3, 256, 512)
    black = (0 - 0.485 * 255) / (0.229 * 255)
    assert torch.allclose(out[0, :, 10:], torch.full_like(out[0, :, 10:], black), atol=1e-4)
    assert out[0, :, 0].min() > 0  # the left strip, brighter than the mean


def test_features_reads_the_published_layout_and_refuses_a_square_only_model(image_dataset, drive_jepa_pt, tmp_path):
    shutil.copytree(image_dataset.root, tmp_path / "ds")
    dataset = Dataset(tmp_path / "ds")
    assert cli(["features", "--dataset", str(dataset.root), "--encoder", "vjepa2", "--checkpoint", str(drive_jepa_pt),
                "--preprocess", "drive-jepa", "--pool", "1,2,4"]) == 0
    table = dataset.read("features")
    row = table.slice(0, 1).to_pylist()[0]
    assert len(row["input_frames"]) == 2  # the preset's 2 frames
    manifest = dataset.manifest()["stages"]["features_vjepa2"]
    assert manifest["preprocess"] == "drive-jepa" and manifest["frames"] == 2
    folder = tmp_path / "hf"
    folder.mkdir()
    (folder / "config.json").write_text("{}")
    (folder / "model.safetensors").write_bytes(b"x")
    from clear_models.features.vjepa2 import VJepa2Encoder

    with pytest.raises(ConfigError, match="not square"):
        VJepa2Encoder(folder, preprocess="drive-jepa")


def test_a_pickle_that_is_not_a_vjepa2_checkpoint_is_named(tmp_path):
    from clear_models.features.vjepa2_vit import load_training_checkpoint

    torch.save({"target_encoder": {"module.backbone.other.weight": torch.zeros(2)}}, tmp_path / "x.pt")
    with pytest.raises(ConfigError, match="not a V-JEPA 2 training checkpoint"):
        load_training_checkpoint(tmp_path / "x.pt")


def test_sharded_checkpoints_with_other_weights_get_other_hashes(tmp_path):
    from safetensors.torch import save_file

    from clear_models.features.vjepa2 import checkpoint_hash
    from clear_models.train.checkpoint import weights_sha256

    for name, value in (("a", 0.0), ("b", 1.0)):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "config.json").write_text("{}")
        save_file({"x": torch.zeros(2)}, str(folder / "model-00001-of-00002.safetensors"))
        save_file({"y": torch.full((2,), value)}, str(folder / "model-00002-of-00002.safetensors"))
        (folder / "model.safetensors.index.json").write_text(
            '{"weight_map": {"x": "model-00001-of-00002.safetensors", "y": "model-00002-of-00002.safetensors"}}')
    assert checkpoint_hash(tmp_path / "a") != checkpoint_hash(tmp_path / "b")
    assert weights_sha256(tmp_path / "a") != weights_sha256(tmp_path / "b")
