"""Score candidate trajectories of one scene as the official NAVSIM evaluation does, for any metric version.

The official ``pdm_score`` simulates and scores the batch [PDM-Closed, candidate] for every
candidate (v2: then the human trajectory alone, for the penalty filter). Only EP couples a
candidate to the reference, so here the reference (and the human), and all N candidates are
simulated in one call and scored as one :class:`SimulatedBatch`; EP then pairs each candidate
with the reference only, never with the rest of the pool.

EC (v2) needs the same candidate's states in the preceding scene of the log: pass them as
``previous`` or add EC afterwards with :func:`with_extended_comfort` (two passes over a log).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from clear_data.errors import ShapeError
from clear_data.pdm.cache.metric_cache import ORIGINAL, MetricCache
from clear_data.pdm.config import CANDIDATE_SAMPLING, Sampling
from clear_data.pdm.scoring.aggregate import apply_human_filter, human_zero_metrics, multiplicative_product
from clear_data.pdm.scoring.batch import MetricResult, ScoringContext, SimulatedBatch, build_batch, scoring_context
from clear_data.pdm.scoring.metrics.extended_comfort import extended_comfort
from clear_data.pdm.scoring.metrics.history_comfort import history_states
from clear_data.pdm.scoring.metrics.progress import ego_progress
from clear_data.pdm.simulation.simulator import simulate_batches
from clear_data.pdm.simulation.trajectory import candidate_poses, sample_poses, sample_times_us

if TYPE_CHECKING:
    from clear_data.pdm.versions import MetricVersion


@dataclass(frozen=True)
class PreviousFrame:
    """The preceding adjacent scene's simulated candidate states, row k = candidate k (NaN rows: absent)."""

    states: np.ndarray  # (N, 41, 11)
    time_us: int  # that scene's start (current frame) timestamp


@dataclass(frozen=True)
class CandidateScores:
    """One metric version's scores of N candidates, with provenance; every array (N,).

    ``values``: the sub-scores (after the human filter, v2) and the aggregate under the version's
    name, in output-column order; ``steps``: the 0.1 s step of each first failure (-1 if none) by
    provenance column (``collision_step``, ``ttc_step``, …); ``tokens``: the objects responsible.
    """

    version: str
    values: dict[str, np.ndarray]
    steps: dict[str, np.ndarray]
    tokens: dict[str, np.ndarray]
    progress_m: np.ndarray  # raw progress along the PDM-Closed centreline, ≥ 0
    reference_masked_progress: float  # PDM-Closed raw progress · multiplicative product (EP's other operand)
    human_failed: tuple[str, ...]  # v2: metrics the human scored 0 on, set to 1 for every candidate
    human_filter_applied: bool  # the filter ran (switched on, version has one, original scene with a human)
    time_us: int  # scene start, for pairing EC with the next scene
    states: np.ndarray  # (N, 41, 11) simulated candidate states (EC of the next scene uses them)
    oncoming_m: np.ndarray | None = None  # (N, 41) centre travel per step outside on-route lanes (DDC's operand)

    def __getitem__(self, column: str) -> np.ndarray:
        """Any output column: a sub-score, the aggregate, ``progress_m``, a step or a token column."""
        if column == "progress_m":
            return self.progress_m
        for group in (self.__dict__["values"], self.__dict__["steps"], self.__dict__["tokens"]):
            if column in group:
                return group[column]
        raise KeyError(f"{self.version} scores have no column {column!r}")

    def __getattr__(self, column: str) -> np.ndarray:
        """``scores.nc`` for ``scores["nc"]`` (only called for names that are not fields)."""
        if column.startswith("__"):
            raise AttributeError(column)
        try:
            return self[column]
        except KeyError as exc:
            raise AttributeError(str(exc)) from None

    def __len__(self) -> int:
        return len(self.progress_m)


def _steps(step: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(step), step, -1).astype(np.int64)


def proposal_scores(version: MetricVersion, batch: SimulatedBatch) -> dict[str, MetricResult]:
    """Every per-proposal sub-score of ``version`` (all but EP and EC), by name."""
    return {s.name: s.compute(batch) for s in version.sub_scores}


def pool_scores(version: MetricVersion, states: np.ndarray, context: ScoringContext) -> dict[str, np.ndarray]:
    """Scores of proposals (N, 41, 11) scored together, EP normalised over the pool, by column.

    ``PDMScorer.score_proposals`` without human history (HC = 1) or a previous frame (EC absent):
    how PDM-Closed ranks its own proposals (the aggregate, under the version's name).
    """
    batch = build_batch(states, context, version.config.scorer, version.config.proposal_sampling)
    results = proposal_scores(version, batch)
    values = {name: r.value for name, r in results.items()}
    values["ep"] = version.progress(ego_progress(batch), multiplicative_product(values, version.multiplicative), None,
                                    version.config.scorer.progress_distance_threshold_m)
    if version.extended_comfort:
        values["ec"] = np.full(len(states), np.nan)
    values[version.name] = version.aggregate(values)
    return values


def reference_poses(cache: MetricCache, version: MetricVersion) -> np.ndarray:
    """PDM-Closed at the 41 proposal instants and, if cached (v2), the human trajectory.  → (1 or 2, 41, 3)"""
    sampling = version.config.proposal_sampling
    sample_t = sample_times_us(cache.ego.time_us, sampling)
    fixed = sample_poses(cache.pdm_closed_time_us, cache.pdm_closed_poses[None], sample_t)[..., :3]  # (1, 41, 3)
    if cache.human_poses is not None:
        fixed = np.concatenate([fixed, candidate_poses(cache.human_poses[None], cache.ego, sampling)])
    return fixed


def score_candidates(version: MetricVersion, cache: MetricCache, poses: np.ndarray, *, human_filter: bool = True,
                     previous: PreviousFrame | None = None, context: ScoringContext | None = None,
                     candidate_sampling: Sampling = CANDIDATE_SAMPLING) -> CandidateScores:
    """Scores of candidates (N, P, 3) given in the ego rear-axle frame at ``candidate_sampling``'s instants.

    The default is NAVSIM's ``Trajectory`` sampling, 8 poses at t = 0.5 … 4 s; ``Sampling(40, 0.1)``
    scores a 10 Hz trajectory from its own 40 poses (``Trajectory(poses, TrajectorySampling(
    time_horizon=4, interval_length=0.1))``, as the GTRS/ZTRS label generator builds it).

    ``human_filter``: v2's penalty filter (official default on; it never runs on synthetic scenes).
    ``previous``: v2, the preceding adjacent scene's candidate states, for EC. ``context``: reuse a
    scene's scoring context (its drivable index keeps the tiles it classified) across calls.
    """
    context = context if context is not None else scoring_context(cache)
    sampling, scorer = version.config.proposal_sampling, version.config.scorer
    # one time loop; the reference (and human) is simulated as its own batch, so its floats depend on the cache only
    fixed, candidates = simulate_batches([reference_poses(cache, version),
                                          candidate_poses(poses, cache.ego, sampling, candidate_sampling)], cache.ego, sampling)
    use_filter = (human_filter and version.human_filter and cache.scene_type == ORIGINAL
                  and cache.human_poses is not None)
    first = 2 if use_filter else 1  # rows: PDM-Closed, [human,] candidates
    history = history_states(cache.past.time_us, cache.past.states, sampling.interval_s) if cache.past is not None else None
    batch = build_batch(np.concatenate([fixed[:first], candidates]), context, scorer, sampling, history)
    results = proposal_scores(version, batch)
    progress = ego_progress(batch)
    multiplicative = multiplicative_product({n: r.value for n, r in results.items()}, version.multiplicative)
    reference_masked = float(progress[0] * multiplicative[0])
    rows = slice(first, None)
    values = {name: r.value[rows] for name, r in results.items()}
    values["ep"] = version.progress(progress[rows], multiplicative[rows], reference_masked,
                                    scorer.progress_distance_threshold_m)
    failed: tuple[str, ...] = ()
    if use_filter:  # the human is scored alone: no history (HC = 1) and EP normalised by itself
        human = {name: float(r.value[1]) for name, r in results.items()}
        human["hc"] = 1.0
        human["ep"] = float(version.progress(progress[1:2], multiplicative[1:2], None, scorer.progress_distance_threshold_m)[0])
        failed = human_zero_metrics(human, version.filtered)
        values = apply_human_filter(values, failed)
    if version.extended_comfort:
        values["ec"] = np.full(len(candidates), np.nan)
        if previous is not None:
            values["ec"] = extended_comfort(candidates, previous.states, _gap_s(cache.ego.time_us, previous.time_us),
                                            sampling.interval_s)
    values[version.name] = version.aggregate(values)
    steps = {s.step_column: _steps(results[s.name].step[rows]) for s in version.sub_scores if s.step_column}
    tokens = {s.token_column: results[s.name].token[rows] for s in version.sub_scores if s.token_column}
    oncoming = next((r.per_step[rows] for r in results.values() if r.per_step is not None), None)
    return CandidateScores(version.name, {c: values[c] for c in version.columns}, steps, tokens, progress[rows],
                           reference_masked, failed, use_filter, int(cache.ego.time_us), candidates, oncoming)


def _gap_s(time_us: int, previous_time_us: int) -> float:
    """Δτ as the one-stage script computes it: ``timepoint.time_s`` (µs · 1e-6) of each, subtracted."""
    return int(time_us) * 1e-6 - int(previous_time_us) * 1e-6


def previous_frame(previous: CandidateScores, previous_ids, candidate_ids) -> PreviousFrame:
    """The preceding scene's states re-ordered to this scene's candidate ids (``--ec-pairs same-id``).

    Row i holds the previous scene's candidate with id ``candidate_ids[i]``, NaN where it has none
    (that candidate's EC is then NaN and its EPDMS uses the denominator 14).
    """
    previous_ids = np.asarray(previous_ids)
    if len(previous_ids) != len(previous.states) or len(np.unique(previous_ids)) != len(previous_ids):
        raise ShapeError(f"previous_frame: {len(previous_ids)} ids for {len(previous.states)} rows, ids must be unique")
    order = np.argsort(previous_ids, kind="stable")
    wanted = np.asarray(candidate_ids)
    at = np.clip(np.searchsorted(previous_ids[order], wanted), 0, len(order) - 1) if len(order) else np.zeros(len(wanted), int)
    found = (previous_ids[order][at] == wanted) if len(order) else np.zeros(len(wanted), bool)
    states = np.full((len(wanted),) + previous.states.shape[1:], np.nan)
    states[found] = previous.states[order[at[found]]]
    return PreviousFrame(states, previous.time_us)


def with_extended_comfort(version: MetricVersion, scores: CandidateScores,
                          previous: CandidateScores | PreviousFrame) -> CandidateScores:
    """Add EC against the preceding adjacent scene's states (same candidate rows) and recompute the aggregate."""
    if not version.extended_comfort:
        raise ShapeError(f"{version.label} has no extended comfort")
    if previous.states.shape != scores.states.shape:
        raise ShapeError(f"with_extended_comfort: previous states {previous.states.shape}, need {scores.states.shape}; "
                         "align the previous scene's rows to this scene's candidate ids (NaN rows where absent)")
    values = dict(scores.values)
    values["ec"] = extended_comfort(scores.states, previous.states, _gap_s(scores.time_us, previous.time_us),
                                    version.config.proposal_sampling.interval_s)
    values[version.name] = version.aggregate(values)
    return replace(scores, values=values)
