"""``clear-data train scorer``: the Cross-Attention Scorer on the contrastive logs' clear-decoder pools, H_LLM or visual
memory; measured on the validation logs' pools (``pipelines.contrastive``)."""

from __future__ import annotations

from clear_data.tables import Dataset
from clear_models.decoder.generator import SPEC as DECODER
from clear_models.scorer.config import preset
from clear_models.scorer.data import load_scorer_pools
from clear_models.scorer.task import ScorerTask
from clear_models.train.distributed import Processes
from clear_models.train.loop import TrainResult, train
from pipelines import contrastive
from pipelines.contrastive import decoder_dir, memory_of, pooled_tokens

run_inputs = contrastive.run_inputs  # the contrastive logs, the decoder whose pools and the LLM whose H_LLM it learns


def train_scorer(job, dataset: Dataset, processes: Processes, logs: dict) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    generator = DECODER.build(dataset, {"checkpoint": str(decoder_dir(job, dataset))})  # whose pools it scores
    train_tokens, held_tokens = pooled_tokens(dataset, generator.name, logs)
    n, metric = data.get("n", 64), data.get("metric", "pdms")
    pools = load_scorer_pools(dataset, generator, train_tokens, n, metric, job.progress)
    held_pools = load_scorer_pools(dataset, generator, held_tokens, n, metric, job.progress)
    memory = memory_of(job, dataset, train_tokens + held_tokens)
    task = ScorerTask(pools, memory, held_pools, memory, config, job.train.seed)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  pools: {len(pools.tokens)} of {len(train_tokens)} scenes ({len(logs['logs'])} contrastive logs) for "
             f"training, {len(held_pools.tokens)} of {len(held_tokens)} scenes ({len(logs['validation_logs'])} validation "
             f"logs) held out, N = {pools.features.shape[1]}; memory {memory.source}; label {metric}"]
    return result, lines
