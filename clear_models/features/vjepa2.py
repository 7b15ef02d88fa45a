"""Frozen V-JEPA 2 (Drive-JEPA or any V-JEPA 2 checkpoint) over the front-camera clip of a scene.

Two checkpoint forms, nothing downloaded:

* a V-JEPA 2 **training checkpoint** file (``FILE.pt``, as Drive-JEPA publishes
  ``vitl_merge_3dataset_e50.pt``): its ``target_encoder`` runs in
  :mod:`~clear_models.features.vjepa2_vit`, which takes positions from the token grid's height and
  width, so non-square inputs are exact;
* a local **transformers directory** (``config.json`` + weights, as ``VJEPA2Model.save_pretrained``
  writes it; a video-classification checkpoint loads too, its head ignored), run by transformers'
  ``VJEPA2Model``, which assumes a square grid — square presets only.

Preprocessing presets (:data:`PRESETS`), in torch so torchvision is not needed:

* ``vjepa2`` — ``VJEPA2VideoProcessor``'s: short side to ``crop·256/224`` (bilinear, antialiased, on
  the uint8 frames), centre crop, ImageNet normalisation (or the mean/std/crop of the directory's
  ``video_preprocessor_config.json``); 4 frames. A stitched L0-F0-R0 panorama is squashed to the
  crop instead (a centre crop would keep F0 only).
* ``drive-jepa`` — Drive-JEPA's: ``CAM_F0[28:-28]`` (28 rows off the top and bottom of a 1080-row
  frame, scaled for other heights) resized to 512 × 256 (W × H), ImageNet normalisation; 2 frames.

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
from clear_models.device import DTYPES, check_device

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
HASHED_SUFFIXES = (".safetensors", ".safetensors.index.json", ".bin", ".bin.index.json", ".pt", ".pth")
HASHED_NAMES = ("config.json", "video_preprocessor_config.json", "preprocessor_config.json")


def checkpoint_hash(checkpoint: Path) -> str:
    """sha256 over a checkpoint's files (names and bytes): every weight file, shard and index, and the
    configs, of a directory; or the one ``.pt`` file. What a features row records, so new weights — in
    any shard — mean new features."""
    checkpoint = Path(checkpoint)
    files = ([checkpoint] if checkpoint.is_file() else
             sorted(p for p in checkpoint.iterdir() if p.is_file() and (p.name in HASHED_NAMES
                                                                      or p.name.endswith(HASHED_SUFFIXES))))
    if not any(p.name.endswith(HASHED_SUFFIXES) for p in files):
        raise ConfigError(f"{checkpoint}: not a V-JEPA 2 checkpoint (a training checkpoint .pt, or a directory with "
                          "config.json and model*.safetensors)")
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.name.encode())
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 22), b""):
                digest.update(chunk)
    return digest.hexdigest()


@dataclass(frozen=True)
class Preprocess:
    height: int
    width: int
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    mode: str = "centre-crop"  # centre-crop | squash (resize straight to height × width) | rows (cut rows, resize)
    cut_rows: int = 0  # mode rows: rows cut off the top and off the bottom of a 1080-row frame (scaled)

    @property
    def square(self) -> bool:
        return self.height == self.width

    @property
    def crop(self) -> int:
        return self.height

    def __call__(self, clips: torch.Tensor) -> torch.Tensor:
        """(B, T, H, W, 3) uint8 → (B, T, 3, height, width) float32, normalised."""
        b, t, h, w, _ = clips.shape
        x = clips.reshape(b * t, h, w, 3).permute(0, 3, 1, 2)  # (BT, 3, H, W) uint8
        size = (self.height, self.width)
        if self.mode == "squash":
            x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False).float()
        elif self.mode == "rows":
            cut = round(self.cut_rows * h / 1080)
            x = F.interpolate(x[:, :, cut:h - cut], size=size, mode="bilinear", antialias=True,
                              align_corners=False).float()
        else:
            s = int(self.crop * 256 / 224)
            nh, nw = (s, int(s * w / h)) if h <= w else (int(s * h / w), s)
            x = F.interpolate(x, size=(nh, nw), mode="bilinear", antialias=True, align_corners=False).float()
            top, left = int((nh - self.crop) / 2.0), int((nw - self.crop) / 2.0)
            x = x[..., top:top + self.crop, left:left + self.crop]
        mean = torch.tensor(self.mean).view(1, 3, 1, 1) * 255
        std = torch.tensor(self.std).view(1, 3, 1, 1) * 255
        return ((x - mean) / std).reshape(b, t, 3, self.height, self.width)


@dataclass(frozen=True)
class Preset:
    """A named preprocessing: how frames are cut and sized, and how many a clip has."""

    name: str
    frames: int
    height: int | None  # None: the checkpoint's crop_size (square)
    width: int | None
    mode: str = "centre-crop"
    cut_rows: int = 0


PRESETS = {"vjepa2": Preset("vjepa2", 4, None, None),
           "drive-jepa": Preset("drive-jepa", 2, 256, 512, "rows", 28)}


def preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ConfigError(f"--preprocess {name}: unknown (have {', '.join(PRESETS)})")
    return PRESETS[name]


class VJepa2Encoder:
    """The frozen encoder: clips in, token grids out (no grad, eval mode, predictor skipped)."""

    def __init__(self, checkpoint: Path, device: str = "cpu", squash: bool = False, pool: tuple[int, int, int] | None = None,
                 dtype: str = "float32", preprocess: str = "vjepa2"):
        checkpoint = Path(checkpoint)
        self.hash = checkpoint_hash(checkpoint)
        self.dtype, self.device, self.pool = DTYPES[dtype], device, pool
        spec = preset(preprocess)
        if checkpoint.is_file():
            from clear_models.features.vjepa2_vit import load_training_checkpoint

            self.model = load_training_checkpoint(checkpoint)
            self.patch, self.tubelet, self.dim = self.model.shape.patch, self.model.shape.tubelet, self.model.shape.dim
            self.preprocess = _preprocess(spec, 256, squash)
            self._hf = False
        else:
            os.environ.setdefault("HF_HUB_OFFLINE", "1")
            os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
            from transformers import VJEPA2Model

            crop = json.loads((checkpoint / "config.json").read_text()).get("crop_size", 256)
            self.preprocess = _preprocess_of(checkpoint, crop, squash) if spec.height is None else _preprocess(spec, crop, squash)
            if not self.preprocess.square:
                raise ConfigError(f"--preprocess {spec.name}: {self.preprocess.height} × {self.preprocess.width} is not "
                                  f"square, and transformers' V-JEPA 2 ({checkpoint}) places tokens on a square grid; give "
                                  "the training checkpoint (.pt) instead")
            # the RoPE grid follows crop_size: load it at the crop the images are cut to
            self.model = VJEPA2Model.from_pretrained(checkpoint, local_files_only=True, crop_size=self.preprocess.crop)
            config = self.model.config
            self.patch, self.tubelet, self.dim = config.patch_size, config.tubelet_size, config.hidden_size
            self._hf = True
        self.model = self.model.to(check_device(device), self.dtype).eval().requires_grad_(False)

    def grid(self, frames: int) -> tuple[int, int, int]:
        """(t, h, w) token grid of a ``frames``-frame clip, before pooling."""
        return (max(frames, self.tubelet) // self.tubelet, self.preprocess.height // self.patch,
                self.preprocess.width // self.patch)

    @torch.no_grad()
    def encode(self, clips: np.ndarray) -> np.ndarray:
        """(B, T, H, W, 3) uint8 → (B, N, D) float16 tokens."""
        x = self.preprocess(torch.from_numpy(np.ascontiguousarray(clips))).to(self.device, self.dtype)
        if self._hf:
            tokens = self.model(pixel_values_videos=x, skip_predictor=True).last_hidden_state  # (B, N, D)
        else:
            tokens = self.model(x)  # (B, N, D)
        if self.pool is not None:
            t, h, w = self.grid(clips.shape[1])
            grid = tokens.reshape(len(tokens), t, h, w, self.dim).permute(0, 4, 1, 2, 3)  # (B, D, t, h, w)
            tokens = F.adaptive_avg_pool3d(grid, self.pool).flatten(2).transpose(1, 2)  # (B, t'h'w', D)
        return tokens.float().cpu().numpy().astype(np.float16)


def _preprocess(spec: Preset, crop: int, squash: bool) -> Preprocess:
    """The preset's sizes (a square ``crop`` when it names none); ``squash`` for a stitched panorama."""
    height, width = spec.height or crop, spec.width or crop
    mode = "squash" if squash else spec.mode
    return Preprocess(height, width, mode=mode, cut_rows=spec.cut_rows)


def _preprocess_of(directory: Path, crop: int, squash: bool) -> Preprocess:
    for name in ("video_preprocessor_config.json", "preprocessor_config.json"):
        path = directory / name
        if path.is_file():
            raw = json.loads(path.read_text())
            size = raw.get("crop_size", crop)
            size = size.get("height", crop) if isinstance(size, dict) else size
            return Preprocess(int(size), int(size), tuple(raw.get("image_mean", IMAGENET_MEAN)),
                              tuple(raw.get("image_std", IMAGENET_STD)), "squash" if squash else "centre-crop")
    return Preprocess(int(crop), int(crop), mode="squash" if squash else "centre-crop")
