"""The CLEAR planner: H_LLM → scheduler (α, N) → decoder (N candidates) → scorer → one trajectory.

Every stage reads only planner-visible inputs (:class:`~clear_data.pools.inputs.PlannerScene`, the
scene's memories). The ablation rows of the paper's Table 3 are the same planner with the scheduler
replaced by a fixed scheme and/or the LLM scorer by one reading the visual features. The decoder's
noise for a scene is the ``clear-decoder`` pool job's for (seed, scene, α, N) — independent of the
batch it is planned in, and the same candidates that scheme's pool holds. The noise is drawn on CPU
and moved to the networks' device (``device``), so a GPU plan ranks the same candidates up to float
rounding; stage times on a GPU wait for its queue (``synchronize``) so they are the stage's own.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from clear_data.pools.inputs import PlannerScene
from clear_data.pools.schemes import Scheme, scheme_seed
from clear_models.data.batch import PlannerInputs
from clear_models.data.memory import SceneMemory
from clear_models.decoder.generator import ClearDecoderGenerator
from clear_models.device import Placement, to_device
from clear_models.scheduler.model import AdaptiveScheduler
from clear_models.scorer.model import CrossAttentionScorer

STAGES = ("scheduler", "decoder", "scorer")


@dataclass(frozen=True)
class Plan:
    scene_token: str
    poses: np.ndarray  # (8, 3)
    alpha: float
    n: int
    scheme_id: int  # -1: a fixed scheme outside the scheduler's grid
    chosen: int  # index of the candidate taken
    score: float  # the scorer's estimate of its pdms


@dataclass
class ClearPlanner:
    decoder: ClearDecoderGenerator
    scorer: CrossAttentionScorer
    scheduler: AdaptiveScheduler | None = None  # None: the fixed scheme
    schemes: list[tuple[float, int]] = field(default_factory=list)  # the scheduler's grid, by scheme id
    fixed: tuple[float, int] = (0.5, 64)  # (α, N) when there is no scheduler
    seed: int = 0
    placement: Placement = field(default_factory=Placement)
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))

    def _sync(self) -> None:
        if not self.placement.is_cpu:
            torch.cuda.synchronize(self.placement.torch_device)

    def schedule(self, memory: SceneMemory | None) -> list[tuple[int, float, int]]:
        """(scheme id, α, N) per scene."""
        start = time.perf_counter()
        if self.scheduler is None:
            out = [(-1, *self.fixed)] * (len(memory.tokens) if memory is not None else 0)
        else:
            device = self.placement.torch_device
            with torch.no_grad(), self.placement.autocast():
                ids = self.scheduler.choose(torch.from_numpy(memory.states).to(device).float(),
                                            torch.from_numpy(memory.mask).to(device)).cpu()
            out = [(int(k), *self.schemes[int(k)]) for k in ids]
        self.seconds["scheduler"] += time.perf_counter() - start
        return out

    def plan(self, scenes: list[PlannerScene], scheduler_memory: SceneMemory | None, scorer_memory: SceneMemory) -> list[Plan]:
        """One plan per scene (memories in the scenes' order)."""
        choices = self.schedule(scheduler_memory if self.scheduler is not None else scorer_memory)
        device = self.placement.torch_device
        plans: list[Plan | None] = [None] * len(scenes)
        for n in sorted({c[2] for c in choices}):  # one batched decoder + scorer pass per N
            rows = [i for i, c in enumerate(choices) if c[2] == n]
            start = time.perf_counter()
            noise = torch.stack([torch.randn(n, self.decoder.model.config.noise_dim, generator=torch.Generator().manual_seed(
                scheme_seed(self.seed, self.decoder.name, scenes[i].scene_token, Scheme(0, choices[i][1], n)))) for i in rows])
            alpha = torch.tensor([choices[i][1] for i in rows], dtype=torch.float32)
            inputs = to_device(PlannerInputs.of([scenes[i] for i in rows]), device)
            with torch.no_grad(), self.placement.autocast():
                out = self.decoder.model(inputs, alpha.to(device), noise.to(device))  # (B, N, ...)
            self._sync()
            self.seconds["decoder"] += time.perf_counter() - start
            start = time.perf_counter()
            with torch.no_grad(), self.placement.autocast():
                scores = self.scorer(out.features, out.poses, torch.from_numpy(scorer_memory.states[rows]).to(device).float(),
                                     torch.from_numpy(scorer_memory.mask[rows]).to(device)).float().cpu().numpy()  # (B, N)
            self.seconds["scorer"] += time.perf_counter() - start
            best = scores.argmax(axis=1)
            poses = out.poses.double().cpu().numpy()
            for b, i in enumerate(rows):
                k, a, _ = choices[i]
                plans[i] = Plan(scenes[i].scene_token, poses[b, best[b]], a, n, k, int(best[b]), float(scores[b, best[b]]))
        return plans
