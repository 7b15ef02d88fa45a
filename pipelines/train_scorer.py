"""``clear-data train scorer``: the Cross-Attention Scorer on the clear-decoder pools, H_LLM or visual memory."""

from __future__ import annotations

import numpy as np
import pyarrow.dataset as ds

from clear_data.tables import Dataset
from clear_data.tables.splits import heldout_mask
from clear_models.data.memory import scene_memory
from clear_models.decoder.generator import SPEC as DECODER
from clear_models.scorer.config import preset
from clear_models.scorer.data import load_scorer_pools
from clear_models.scorer.task import ScorerTask
from clear_models.train.checkpoint import run_directory
from clear_models.train.distributed import Processes
from clear_models.train.loop import TrainResult, train


def train_scorer(job, dataset: Dataset, processes: Processes) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    run = run_directory(dataset.root, "decoder", data.get("decoder", "default"))  # whose pools it scores
    generator = DECODER.build(dataset, {"checkpoint": str(run)})
    scenes = sorted(dataset.read("labels", columns=["scene_token"], filter=ds.field("generator") == generator.name)
                    .column("scene_token").to_pylist())
    pools = load_scorer_pools(dataset, generator, scenes, data.get("n", 64), data.get("metric", "pdms"), job.progress)
    memory = scene_memory(dataset, data.get("memory", "llm"), scenes, data.get("encoder", "bev"))
    held = heldout_mask(pools.tokens, data.get("heldout_fraction", 0.1))
    held_scenes = np.flatnonzero(heldout_mask(memory.tokens, data.get("heldout_fraction", 0.1)))
    task = ScorerTask(pools.take(np.flatnonzero(~held)), memory, pools.take(np.flatnonzero(held)), memory, config,
                      job.train.seed)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  pools: {int((~held).sum())} for training, {int(held.sum())} held out ({len(held_scenes)} scenes), "
             f"N = {pools.features.shape[1]}; memory {memory.source}; label {data.get('metric', 'pdms')}"]
    return result, lines
