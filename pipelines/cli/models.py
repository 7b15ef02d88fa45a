"""The model commands: features, train, llm-features (and, as they land, plan, evaluate, report)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipelines.cli.common import dataset_arg, device_args, parser, placement, workers_arg


def _grid(text: str) -> tuple[int, int, int]:
    try:
        t, h, w = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T,H,W (e.g. 2,4,4), got {text!r}") from None
    return t, h, w


def _add_features(sub):
    p = parser(sub, "features", "scene features per scene (bev raster or frozen V-JEPA 2) → table features")
    dataset_arg(p)
    p.add_argument("--encoder", choices=("bev", "vjepa2"), default="bev",
                   help="bev: raster of the tables (the synthetic world's default); vjepa2: frozen video backbone")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="vjepa2: a V-JEPA 2 training checkpoint FILE.pt (its target_encoder; Drive-JEPA's published "
                        "weights) or a transformers directory (config.json + model*.safetensors)")
    p.add_argument("--preprocess", choices=("vjepa2", "drive-jepa"), default="vjepa2",
                   help="vjepa2: square centre crop, 4 frames; drive-jepa: CAM_F0[28:-28] resized to 512x256, 2 frames "
                        "(needs the .pt checkpoint)")
    p.add_argument("--frames", type=int, default=None, help="vjepa2: history frames per clip, the current one last "
                                                             "(default: the preset's)")
    p.add_argument("--stitched", action="store_true", help="vjepa2: the L0-F0-R0 panorama instead of CAM_F0")
    p.add_argument("--pool", type=_grid, default=None, metavar="T,H,W",
                   help="vjepa2: average-pool the token grid to T×H×W tokens (default: keep all)")
    p.add_argument("--batch-size", type=int, default=8, help="vjepa2: clips per forward pass")
    device_args(p, "the vjepa2 encoder")
    workers_arg(p)
    p.set_defaults(func=_features)


def _features(args) -> int:
    from pipelines.features import FeaturesConfig, run

    where = placement(args)
    summary = run(FeaturesConfig(args.dataset, args.encoder, args.checkpoint, args.frames, args.stitched, args.pool,
                                 args.batch_size, where.device, args.workers, dtype=where.dtype,
                                 preprocess=args.preprocess))
    print(summary.render())
    return summary.exit_code


def _add_train(sub):
    from pipelines.models import MODELS

    p = parser(sub, "train", "train one of CLEAR's networks → DATASET/models/<model>/<run>/",
               description="Train one of CLEAR's networks with the shared loop. Settings: pipelines/configs/"
                           "train_<model>.toml, then --config, then flags. Rerun to resume an interrupted run; "
                           "torchrun --nproc_per_node N -m pipelines.cli train … runs DDP.")
    p.add_argument("model", choices=sorted(MODELS), help="the network")
    dataset_arg(p)
    p.add_argument("--name", dest="run", default="default", help="run name, a folder under models/<model>/ (not --run: torchrun would take it)")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--preset", default=None, help="model size preset (see the model's config.py)")
    start.add_argument("--base", type=Path, default=None, metavar="DIR",
                       help="llm: a local Qwen 3.5 checkpoint directory to fine-tune (its tokenizer too); nothing is "
                            "downloaded")
    p.add_argument("--config", type=Path, default=None, help="a TOML layered over pipelines/configs/train_<model>.toml")
    p.add_argument("--epochs", type=int, default=None, help="epochs (default: from the config)")
    p.add_argument("--batch-size", type=int, default=None, help="batch size per process (default: from the config)")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (default: from the config)")
    p.add_argument("--seed", type=int, default=None, help="seed of weights, batches and noise (default: from the config)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (rerun resumes)")
    p.add_argument("--restart", action="store_true", help="discard the run's checkpoints and start it over")
    device_args(p, "the model and its batches")
    p.set_defaults(func=_train)


def _train(args) -> int:
    from pipelines.train import TrainJob, load_settings, run

    if args.base is not None and args.model != "llm":
        from clear_data.errors import ConfigError

        raise ConfigError(f"--base is for `train llm`, not {args.model}")
    placement(args)  # refuse a missing GPU before any data is read
    overrides = {"model": {"preset": args.preset, "base": str(args.base.resolve()) if args.base is not None else None},
                 "train": {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr, "seed": args.seed,
                           "max_steps": args.max_steps, "device": args.device, "dtype": args.dtype}}
    settings = load_settings(args.model, args.config, overrides)
    summary = run(TrainJob(args.dataset, args.model, args.run, settings, args.restart))
    if summary.main:
        print(summary.render())
    return 0


def _add_llm_features(sub):
    p = parser(sub, "llm-features", "hidden states of the fine-tuned LLM per scene prompt → table llm_features",
               description="Hidden states H_LLM of the fine-tuned LLM per scene → table llm_features: the scene prompt of "
                           "the qa table and one fixed question (no answer), as the checkpoint was trained to read it, the chosen\n"
                           "layers at the last K tokens, float16, with the model hash. A new checkpoint redoes every shard.")
    dataset_arg(p)
    p.add_argument("--checkpoint", type=Path, required=True, metavar="DIR",
                   help="a `train llm` run directory (DATASET/models/llm/<run>), or any local Qwen 3.5 checkpoint")
    p.add_argument("--layers", type=int, nargs="+", default=[-1], metavar="I",
                   help="hidden_states indices, one or more (-1 12): 0 = embeddings, -1 = last layer (after the final norm)")
    p.add_argument("--last-k", type=int, default=8, help="keep the last K prompt tokens")
    p.add_argument("--batch-size", type=int, default=8, help="prompts per forward pass")
    p.add_argument("--max-length", type=int, default=1024, help="prompt tokens kept (cut from the front)")
    p.add_argument("--question", default=None, metavar="TEXT",
                   help="the question asked after every scene prompt (default: the QA templates' planning question; "
                        "'' for none: the bare prompt)")
    device_args(p, "the LLM")
    p.set_defaults(func=_llm_features)


def _llm_features(args) -> int:
    from pipelines.llm_features import PLAN_QUESTION, LlmFeaturesConfig, run

    question = PLAN_QUESTION if args.question is None else (args.question or None)
    where = placement(args)
    summary = run(LlmFeaturesConfig(args.dataset, args.checkpoint, tuple(args.layers), args.last_k, args.batch_size,
                                    args.max_length, question, device=where.device, dtype=where.dtype))
    print(summary.render())
    return summary.exit_code


COMMANDS = (_add_features, _add_train, _add_llm_features)
