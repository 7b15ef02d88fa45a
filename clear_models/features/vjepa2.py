"""Frozen V-JEPA 2 (Drive-JEPA or any V-JEPA 2 checkpoint) over the front-camera clip of a scene.

The checkpoint is a local transformers directory (``config.json`` + ``model.safetensors``, as
``VJEPA2Model.save_pretrained`` writes it; a video-classification checkpoint loads too, its head
ignored). Nothing is downloaded. Preprocessing is ``VJEPA2VideoProcessor``'s, written in torch so
torchvision is not needed: short side to ``crop·256/224`` (bilinear, antialiased, on the uint8
frames), centre crop, ImageNet normalisation — or the mean/std/crop of the directory's
``video_preprocessor_config.json`` when it has one. A stitched L0-F0-R0 panorama is squashed to
the crop instead (a centre crop would keep F0 only).

Output tokens are the encoder's last hidden states, t-major then row then column
(``(T/tubelet)·(H/patch)·(W/patch)`` tokens of ``hidden_size``), optionally average-pooled to a
coarser (t, h, w) grid so a ViT-L clip does not cost a megabyte per scene.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from clear_data.errors import ConfigError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
WEIGHT_FILES = ("config.json", "model.safetensors", "video_preprocessor_config.json", "preprocessor_config.json")


def checkpoint_hash(directory: Path) -> str:
    """sha256 over the checkpoint's config and weight files (names and bytes): what a features row records."""
    directory = Path(directory)
    digest = hashlib.sha256()
    found = False
    for name in WEIGHT_FILES:
        path = directory / name
        if path.is_file():
            found = True
            digest.update(name.encode())
            with path.open("rb") as f:
                for chunk in iter(lambda: f.read(1 << 22), b""):
                    digest.update(chunk)
    if not found:
        raise ConfigError(f"{directory}: not a V-JEPA 2 checkpoint directory (no config.json / model.safetensors)")
    return digest.hexdigest()


@dataclass(frozen=True)
class Preprocess:
    crop: int
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    squash: bool = False  # resize straight to crop × crop (stitched panoramas) instead of short side + centre crop

    def __call__(self, clips: torch.Tensor) -> torch.Tensor:
        """(B, T, H, W, 3) uint8 → (B, T, 3, crop, crop) float32, normalised."""
        b, t, h, w, _ = clips.shape
        x = clips.reshape(b * t, h, w, 3).permute(0, 3, 1, 2)  # (BT, 3, H, W) uint8
        if self.squash:
            x = F.interpolate(x, size=(self.crop, self.crop), mode="bilinear", antialias=True, align_corners=False).float()
        else:
            s = int(self.crop * 256 / 224)
            nh, nw = (s, int(s * w / h)) if h <= w else (int(s * h / w), s)
            x = F.interpolate(x, size=(nh, nw), mode="bilinear", antialias=True, align_corners=False).float()
            top, left = int((nh - self.crop) / 2.0), int((nw - self.crop) / 2.0)
            x = x[..., top:top + self.crop, left:left + self.crop]
        mean = torch.tensor(self.mean).view(1, 3, 1, 1) * 255
        std = torch.tensor(self.std).view(1, 3, 1, 1) * 255
        return ((x - mean) / std).reshape(b, t, 3, self.crop, self.crop)


class VJepa2Encoder:
    """The frozen encoder: clips in, token grids out (no grad, eval mode, predictor skipped)."""

    def __init__(self, directory: Path, device: str = "cpu", squash: bool = False, pool: tuple[int, int, int] | None = None):
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
        from transformers import VJEPA2Model

        directory = Path(directory)
        self.hash = checkpoint_hash(directory)
        crop = json.loads((directory / "config.json").read_text()).get("crop_size", 256)
        self.preprocess = _preprocess_of(directory, crop, squash)
        # the RoPE grid follows crop_size: load it at the crop the images are cut to
        self.model = VJEPA2Model.from_pretrained(directory, local_files_only=True, crop_size=self.preprocess.crop)
        self.model = self.model.to(device).eval().requires_grad_(False)
        self.device = device
        config = self.model.config
        self.patch, self.tubelet, self.dim = config.patch_size, config.tubelet_size, config.hidden_size
        self.pool = pool

    def grid(self, frames: int) -> tuple[int, int, int]:
        """(t, h, w) token grid of a ``frames``-frame clip, before pooling."""
        side = self.preprocess.crop // self.patch
        return (max(frames, self.tubelet) // self.tubelet, side, side)

    @torch.no_grad()
    def encode(self, clips: np.ndarray) -> np.ndarray:
        """(B, T, H, W, 3) uint8 → (B, N, D) float16 tokens."""
        x = self.preprocess(torch.from_numpy(np.ascontiguousarray(clips))).to(self.device)
        tokens = self.model(pixel_values_videos=x, skip_predictor=True).last_hidden_state  # (B, N, D)
        if self.pool is not None:
            t, h, w = self.grid(clips.shape[1])
            grid = tokens.reshape(len(tokens), t, h, w, self.dim).permute(0, 4, 1, 2, 3)  # (B, D, t, h, w)
            tokens = F.adaptive_avg_pool3d(grid, self.pool).flatten(2).transpose(1, 2)  # (B, t'h'w', D)
        return tokens.float().cpu().numpy().astype(np.float16)


def _preprocess_of(directory: Path, crop: int, squash: bool) -> Preprocess:
    for name in ("video_preprocessor_config.json", "preprocessor_config.json"):
        path = directory / name
        if path.is_file():
            raw = json.loads(path.read_text())
            size = raw.get("crop_size", crop)
            size = size.get("height", crop) if isinstance(size, dict) else size
            return Preprocess(int(size), tuple(raw.get("image_mean", IMAGENET_MEAN)),
                              tuple(raw.get("image_std", IMAGENET_STD)), squash)
    return Preprocess(int(crop), squash=squash)
