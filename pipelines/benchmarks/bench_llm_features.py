"""Hidden-state extraction (``clear-data llm-features``) on CPU: scenes/s of the tiny LLM, and the
projected cost of Qwen 3.5 0.8B.

    OMP_NUM_THREADS=1 python -m pipelines.benchmarks.bench_llm_features --dataset D [--checkpoint RUN]
        [--scenes 64] [--batch-size 8] [--scaled-layers 4] [--scaled-scenes 8] [--base-config config.json]

Tiny: the exported run (``--checkpoint``, read as llm-features reads it), or a freshly built tiny
model with a BPE trained on the prompts (the cost does not depend on the weights), over the
first ``--scenes`` scene prompts of the dataset, through :func:`~clear_models.llm.hidden.extract_hidden`
exactly as the stage calls it (last layer, K = 8, ``--batch-size``), median of 3 passes.

0.8B, two projections, both printed:

* **measured, size-scaled** (the figure to use): a Qwen 3.5 with the 0.8B's widths and layer
  layout — hidden 1024, MLP 3584, 8 × 256 gated full-attention heads (2 KV), 16 × 128 Gated
  DeltaNet heads, three linear-attention layers per full one — but ``--scaled-layers`` layers
  instead of 24, randomly initialised, timed on the same prompts; its time per token × 24 /
  layers is the 0.8B body's (each layer costs the same; the embedding lookup and one LM-head
  position per prompt are negligible). ``--base-config`` reads the widths from a real
  checkpoint's ``config.json`` instead of the built-in ones (the public Qwen3.5-0.8B config).
* **FLOPs ratio**: the tiny model's measured time × forward FLOPs per token (0.8B) / (tiny),
  FLOPs counted from the configs at the measured mean prompt length (projections, attention
  scores and values, the delta-rule state updates, the MLP). Small matrices run at a lower
  FLOP rate than large ones on a CPU, so this one overstates the 0.8B cost; the achieved
  GFLOP/s of both measured models are printed to show by how much.

Token counts are the tiny BPE's; Qwen's own tokenizer also writes one digit per token, so a
prompt's length is similar (the per-token figures rescale any other length). Prompts are
processed with right padding in batches (the stage's layout). The load average is printed: the
machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

QWEN35_08B = {  # text tower of Qwen/Qwen3.5-0.8B (public config.json); --base-config reads a real one
    "hidden_size": 1024, "intermediate_size": 3584, "num_hidden_layers": 24, "num_attention_heads": 8,
    "num_key_value_heads": 2, "head_dim": 256, "linear_num_key_heads": 16, "linear_num_value_heads": 16,
    "linear_key_head_dim": 128, "linear_value_head_dim": 128, "linear_conv_kernel_dim": 4, "vocab_size": 248320,
    "layer_types": ["linear_attention", "linear_attention", "linear_attention", "full_attention"] * 6,
}
_SIZE_KEYS = ("hidden_size", "intermediate_size", "num_attention_heads", "num_key_value_heads", "head_dim",
              "linear_num_key_heads", "linear_num_value_heads", "linear_key_head_dim", "linear_value_head_dim",
              "linear_conv_kernel_dim")


def flops_per_token(cfg: dict, tokens: float) -> float:
    """Forward FLOPs per prompt token of a Qwen 3.5 text body (2 per multiply-add) at mean prompt length ``tokens``."""
    d, f = cfg["hidden_size"], cfg["intermediate_size"]
    h, kv, hd = cfg["num_attention_heads"], cfg["num_key_value_heads"], cfg["head_dim"]
    hk, hv, dk, dv = (cfg[k] for k in ("linear_num_key_heads", "linear_num_value_heads", "linear_key_head_dim",
                                       "linear_value_head_dim"))
    full = d * (2 * h * hd + 2 * kv * hd) + h * hd * d + h * hd * tokens  # q (with gate), k, v, o; QK and AV over ~T/2
    qkv = 2 * hk * dk + hv * dv
    linear = d * (qkv + hv * dv + 2 * hv) + hv * dv * d + qkv * cfg["linear_conv_kernel_dim"] + 4 * hv * dk * dv
    mlp = 3 * d * f
    macs = sum((full if kind == "full_attention" else linear) + mlp for kind in cfg["layer_types"])
    return 2.0 * macs


def _time(model, tokenizer, texts: list[str], batch_size: int, repeats: int = 3) -> float:
    from clear_models.llm.hidden import extract_hidden

    extract_hidden(model, tokenizer, texts[:batch_size], batch_size=batch_size)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        extract_hidden(model, tokenizer, texts, layers=(-1,), last_k=8, batch_size=batch_size)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", type=Path, required=True, help="a dataset with a qa table (the prompts)")
    parser.add_argument("--checkpoint", type=Path, default=None, help="a train llm run directory (default: a fresh tiny)")
    parser.add_argument("--scenes", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--scaled-layers", type=int, default=4, help="layers of the size-scaled 0.8B (a multiple of 4)")
    parser.add_argument("--scaled-scenes", type=int, default=8, help="scenes timed on the size-scaled 0.8B")
    parser.add_argument("--base-config", type=Path, default=None, help="a real Qwen 3.5 config.json for the 0.8B widths")
    args = parser.parse_args(argv)

    from clear_data.qa import scene_prompts
    from clear_data.tables import Dataset
    from clear_models.llm.features import SceneReader, load_reader
    from clear_models.llm.model import QwenPreset, build_model, text_config
    from clear_models.llm.tokenizer import special_ids, train_tokenizer

    prompts = [p for _, p in sorted(scene_prompts(Dataset(args.dataset)).items())][:args.scenes]
    if args.checkpoint is not None:
        reader = load_reader(args.checkpoint)
    else:
        tokenizer = train_tokenizer(prompts, 2048)
        reader = SceneReader(build_model("tiny", tokenizer), tokenizer, "fresh")
    texts = [reader.text(p) for p in prompts]
    lengths = [len(reader.tokenizer(t, add_special_tokens=False)["input_ids"]) for t in texts]
    mean_tokens = float(np.mean(lengths))
    tiny_cfg = reader.model.config.to_dict()
    tiny_s = _time(reader.model, reader.tokenizer, texts, args.batch_size)
    tiny_ms_token = 1e3 * tiny_s / sum(lengths)

    big = dict(QWEN35_08B)
    if args.base_config is not None:
        raw = json.loads(args.base_config.read_text())
        big.update({k: v for k, v in raw.get("text_config", raw).items() if k in big})
    layers = args.scaled_layers
    spec = QwenPreset(hidden_size=big["hidden_size"], intermediate_size=big["intermediate_size"], num_layers=layers,
                      num_heads=big["num_attention_heads"], num_kv_heads=big["num_key_value_heads"], head_dim=big["head_dim"],
                      linear_key_heads=big["linear_num_key_heads"], linear_value_heads=big["linear_num_value_heads"],
                      linear_key_dim=big["linear_key_head_dim"], linear_value_dim=big["linear_value_head_dim"],
                      conv_kernel=big["linear_conv_kernel_dim"], hybrid=True)
    ids = special_ids(reader.tokenizer)
    from transformers import Qwen3_5ForCausalLM

    torch.manual_seed(0)
    scaled = Qwen3_5ForCausalLM(text_config(spec, len(reader.tokenizer), ids["pad"], ids["eos"])).eval()
    scaled_texts = texts[:args.scaled_scenes]
    scaled_tokens = sum(lengths[:args.scaled_scenes])
    scaled_s = _time(scaled, reader.tokenizer, scaled_texts, args.batch_size, repeats=1)
    scaled_ms_token = 1e3 * scaled_s / scaled_tokens
    scaled_cfg = {**{k: big[k] for k in _SIZE_KEYS}, "layer_types": list(scaled.config.layer_types)}
    projected_ms_token = scaled_ms_token * len(big["layer_types"]) / layers

    tiny_flops = flops_per_token(tiny_cfg, mean_tokens)
    scaled_flops = flops_per_token(scaled_cfg, mean_tokens)
    big_flops = flops_per_token(big, mean_tokens)
    ratio_ms_token = tiny_ms_token * big_flops / tiny_flops

    def per_scene(ms_token: float) -> float:
        return ms_token * mean_tokens / 1e3  # seconds

    print(f"load average {os.getloadavg()[0]:.2f}, torch threads {torch.get_num_threads()}, "
          f"{len(texts)} scenes, mean prompt {mean_tokens:.0f} tokens (min {min(lengths)}, max {max(lengths)}), "
          f"batch {args.batch_size}, last layer, K = 8")
    print(f"tiny ({sum(p.numel() for p in reader.model.parameters()):,} parameters): {len(texts) / tiny_s:.1f} scenes/s, "
          f"{tiny_ms_token:.3f} ms/token, {tiny_flops / 1e6:.1f} MFLOP/token → {tiny_flops / tiny_ms_token / 1e6:.1f} GFLOP/s")
    print(f"size-scaled 0.8B ({layers} of {len(big['layer_types'])} layers, {len(scaled_texts)} scenes): "
          f"{scaled_ms_token:.2f} ms/token, {scaled_flops / 1e9:.2f} GFLOP/token → "
          f"{scaled_flops / scaled_ms_token / 1e6:.1f} GFLOP/s")
    print(f"0.8B projected from the size-scaled run: {projected_ms_token:.1f} ms/token, {per_scene(projected_ms_token):.1f} s/scene "
          f"({1 / per_scene(projected_ms_token):.3f} scenes/s), {per_scene(projected_ms_token) * 1000 / 3600:.1f} core-hours "
          f"per 1,000 scenes")
    print(f"0.8B projected by FLOPs ratio ({big_flops / 1e9:.2f} / {tiny_flops / 1e9:.4f} GFLOP/token = "
          f"{big_flops / tiny_flops:.0f}x): {ratio_ms_token:.1f} ms/token, {per_scene(ratio_ms_token):.1f} s/scene")


if __name__ == "__main__":
    main()
