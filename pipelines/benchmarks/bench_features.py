"""Scene-features throughput on CPU, per encoder: the features stage's scenes/s.

    python -m pipelines.benchmarks.bench_features --dataset DATASET [--workers 1] [--vit-l]

``bev``: the stage from scratch on the dataset (its markers retracted first; the stage is
deterministic). ``vjepa2``: the stage with a randomly initialised V-JEPA 2 of the tests' tiny size
(the cost does not depend on the weights) when the dataset has camera images; with ``--vit-l``
also one forward pass of a ViT-L-sized V-JEPA 2 (Drive-JEPA's backbone size, 24 layers × 1024,
crop 256, 16 frames → 4 timed clips) to project the real checkpoint's per-scene cost. The load
average is printed beside the figures: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from clear_data.features.table import features_stage
from clear_data.tables import Dataset
from pipelines.features import FeaturesConfig, run

TINY = dict(crop_size=32, frames_per_clip=4, patch_size=16, tubelet_size=2, hidden_size=32, num_hidden_layers=2,
            num_attention_heads=4, mlp_ratio=2.0, pred_hidden_size=16, pred_num_attention_heads=2,
            pred_num_hidden_layers=1, num_pooler_layers=1)
VIT_L = dict(crop_size=256, frames_per_clip=16, patch_size=16, tubelet_size=2, hidden_size=1024, num_hidden_layers=24,
             num_attention_heads=16, mlp_ratio=4.0, pred_hidden_size=384, pred_num_attention_heads=12,
             pred_num_hidden_layers=1, num_pooler_layers=1)


def _stage(dataset: Dataset, config: FeaturesConfig) -> tuple[float, int]:
    stage = features_stage(config.encoder).name
    for marker in dataset.markers(stage):
        dataset.retract(stage, marker.shard)
    start = time.perf_counter()
    summary = run(config)
    return time.perf_counter() - start, summary.scenes


def _vit_l_clip_seconds(clips: int = 2) -> float:
    import torch
    from transformers import VJEPA2Config, VJEPA2Model

    model = VJEPA2Model(VJEPA2Config(**VIT_L)).eval()
    video = torch.randn(1, VIT_L["frames_per_clip"], 3, VIT_L["crop_size"], VIT_L["crop_size"])
    with torch.inference_mode():
        model(video, skip_predictor=True)
        start = time.perf_counter()
        for _ in range(clips):
            model(video, skip_predictor=True)
    return (time.perf_counter() - start) / clips


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--vit-l", action="store_true", help="also time one ViT-L-sized V-JEPA 2 clip (slow)")
    args = parser.parse_args(argv)
    dataset = Dataset(args.dataset)
    load0 = os.getloadavg()[0]
    seconds, scenes = _stage(dataset, FeaturesConfig(dataset.root, workers=args.workers, progress=False))
    print(f"bev: {scenes} scenes in {seconds:.1f} s = {scenes / seconds:.1f} scenes/s with {args.workers} worker(s)")
    if dataset.has_table("cameras"):
        import torch
        from transformers import VJEPA2Config, VJEPA2Model

        with tempfile.TemporaryDirectory() as folder:
            torch.manual_seed(0)
            VJEPA2Model(VJEPA2Config(**TINY)).save_pretrained(folder)
            seconds, scenes = _stage(dataset, FeaturesConfig(dataset.root, "vjepa2", Path(folder), progress=False))
        if scenes:
            print(f"vjepa2 (tiny, crop 32, 4 frames): {scenes} scenes in {seconds:.1f} s = {scenes / seconds:.1f} scenes/s "
                  "(image decoding + clip assembly dominate)")
    if args.vit_l:
        clip = _vit_l_clip_seconds()
        print(f"vjepa2 ViT-L (Drive-JEPA size, crop 256, 16 frames): {clip:.1f} s per clip on CPU = "
              f"{1 / clip:.2f} scenes/s; navtrain's 103,288 scenes ≈ {103_288 * clip / 3600:.0f} CPU-hours")
    print(f"load average {load0:.2f} → {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
