"""One scene's labels for all K vocabulary entries, in a label setting's EP mode, filter, EC option and rule.

The entries are scored by the official-evaluation path (:func:`score_candidates`), ``chunk`` at a
time to bound memory (each entry's sub-scores, progress and states are independent of the batch
it rides in; the expert rides along for ``--ec expert``), from their own poses at their own rate:
8 poses at 2 Hz, or 40 at 10 Hz (``Sampling(40, 0.1)``, as the GTRS/ZTRS generator builds a
``Trajectory`` of its vocabulary). Then the setting's rule (:mod:`clear_data.labels.rules`): EP
under the progress mode from the unfiltered multiplicative product, the human filter (the human
scored alone, once per scene, in the first slice's call), the aggregate; then EC against the
preceding scene. Rule ``navsim`` in ``official`` mode equals ``score_candidates`` itself.

Also GoalFlow's label: DAC of the footprint at each entry's final pose, unsimulated
(``PDMScorer.score_dac`` with ``_calculate_drivable_area_compliance_lastpoints``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import relative_to_absolute
from clear_data.labels.rules import apply_rule
from clear_data.labels.settings import LabelSettings
from clear_data.pdm.cache.metric_cache import MetricCache
from clear_data.pdm.config import CANDIDATE_SAMPLING, HEADING, STATE_SIZE, Sampling, X, Y
from clear_data.pdm.scoring.areas import ego_areas
from clear_data.pdm.scoring.batch import ScoringContext, scoring_context
from clear_data.pdm.scoring.evaluate import CandidateScores, PreviousFrame, score_candidates, with_extended_comfort
from clear_data.pdm.scoring.footprint import ego_footprint

CHUNK = 4096  # entries simulated and scored per call: bounds a worker (peak RSS ~0.5-0.6 GB at K = 8192)
SAMPLINGS = {2: CANDIDATE_SAMPLING, 10: Sampling(40, 0.1)}  # a vocabulary's pose rate → its Trajectory sampling


def entry_sampling(poses: np.ndarray) -> Sampling:
    """The sampling of entries (K, P, 3) over 4 s: 8 poses → 2 Hz, 40 → 10 Hz."""
    for sampling in SAMPLINGS.values():
        if poses.shape[1] == sampling.num_poses:
            return sampling
    raise ShapeError(f"vocabulary entries of {poses.shape[1]} poses: expected 8 (2 Hz) or 40 (10 Hz) over 4 s")


@dataclass(frozen=True)
class EntryScores:
    """One scene's labels; every array (K,), entry k = vocabulary entry k."""

    scene_token: str
    values: dict[str, np.ndarray]  # the version's columns: sub-scores and the aggregate (under the version's name)
    progress_m: np.ndarray  # raw progress along the PDM-Closed centreline
    goal_dac: np.ndarray  # GoalFlow's DAC at the final pose
    reference_masked_progress: float  # PDM-Closed raw progress · its multiplicative product
    human_failed: tuple[str, ...]
    human_filter_applied: bool
    ec_previous_scene: str | None  # scene EC was computed against (None: EC NaN)


@dataclass(frozen=True)
class SceneFrames:
    """What the next scene's EC may compare against: the entries' and the expert's simulated states."""

    entries: PreviousFrame | None  # (K, 41, 11); None unless kept (--ec same-entry)
    expert: PreviousFrame | None  # (1, 41, 11); None unless simulated


def goal_drivable_area_compliance(cache: MetricCache, poses: np.ndarray, context: ScoringContext) -> np.ndarray:
    """1, or 0 where the ego footprint at the final pose (t = 4 s, not simulated) leaves the drivable area.  → (K,)

    ``poses`` (K, P, 3), the last row the goal: P = 1 for a goal-point vocabulary (GoalFlow's (K, 3)).
    """
    goal = relative_to_absolute(np.asarray(poses, dtype=np.float64)[:, -1], cache.ego.rear_axle)  # (K, 3) global
    states = np.zeros((len(goal), 1, STATE_SIZE))  # (K, 1, 11): one state per entry
    states[:, 0, [X, Y, HEADING]] = goal
    areas = ego_areas(context.drivable, ego_footprint(states).coords, context.route_lane_ids)
    return np.where(areas.non_drivable[:, -1], 0.0, 1.0)


@dataclass(frozen=True)
class _Scored:
    entries: CandidateScores  # unfiltered values, no provenance; states (K, 41, 11) when kept, else empty
    human_failed: tuple[str, ...]
    human_filter_applied: bool
    expert: PreviousFrame | None  # the expert's simulated states (1, 41, 11), when it rode along


def _scored_in_chunks(settings: LabelSettings, cache: MetricCache, poses: np.ndarray, expert: np.ndarray | None,
                      context: ScoringContext, chunk: int, keep_states: bool) -> _Scored:
    """``score_candidates`` over ``chunk``-entry slices, the expert riding last, put back together.

    The first slice runs with the human filter (its human-only pass gives the scene's failed
    metrics); only when the human failed something is that slice scored again without it, since
    EP needs the unfiltered product. No other row depends on the batch it rides in, so a 10 Hz
    vocabulary's expert (8 poses at 2 Hz) is simulated in a call of its own.
    """
    version = settings.version
    sampling = entry_sampling(poses)
    rides = expert is not None and sampling == CANDIDATE_SAMPLING
    rows = np.concatenate([poses, np.asarray(expert, dtype=np.float64)[None]]) if rides else poses
    parts, failed, applied = [], (), False
    for i, start in enumerate(range(0, len(rows), chunk)):
        part = score_candidates(version, cache, rows[start:start + chunk], human_filter=settings.filter_on and i == 0,
                                context=context, candidate_sampling=sampling)
        if i == 0 and settings.filter_on:
            failed, applied = part.human_failed, part.human_filter_applied
            if failed:
                part = score_candidates(version, cache, rows[start:start + chunk], human_filter=False, context=context,
                                        candidate_sampling=sampling)
        parts.append(part)
    k = len(poses)
    values = {c: np.concatenate([p.values[c] for p in parts])[:k] for c in version.columns}
    states = np.concatenate([p.states for p in parts])[:k] if keep_states else np.empty((0,))
    frame = None
    if rides:
        frame = PreviousFrame(parts[-1].states[-1:], parts[-1].time_us)
    elif expert is not None:
        alone = score_candidates(version, cache, np.asarray(expert, dtype=np.float64)[None], human_filter=False,
                                 context=context)
        frame = PreviousFrame(alone.states, alone.time_us)
    oncoming = (np.concatenate([p.oncoming_m for p in parts])[:k] if all(p.oncoming_m is not None for p in parts)
                else None)
    entries = CandidateScores(version.name, values, {}, {}, np.concatenate([p.progress_m for p in parts])[:k],
                              parts[0].reference_masked_progress, (), False, parts[0].time_us, states, oncoming)
    return _Scored(entries, failed, applied, frame)


def score_entries(settings: LabelSettings, cache: MetricCache, poses: np.ndarray, expert: np.ndarray | None = None, *,
                  context: ScoringContext | None = None, previous: PreviousFrame | None = None,
                  previous_scene: str | None = None, chunk: int = CHUNK) -> tuple[EntryScores, SceneFrames]:
    """Labels of the K entries ``poses`` (K, 8, 3) at 2 Hz or (K, 40, 3) at 10 Hz for the scene of ``cache``.

    ``expert`` (8, 3): the scene's logged future, simulated beside the entries for ``--ec expert``
    (None: no expert frame). ``previous``: the preceding adjacent scene's frame to compare EC
    against, shaped (K, 41, 11) (the caller picks entries or the broadcast expert); None: EC NaN.
    """
    version = settings.version
    context = context if context is not None else scoring_context(cache)
    poses = np.asarray(poses, dtype=np.float64)
    keep = settings.ec == "same-entry"
    scored = _scored_in_chunks(settings, cache, poses, expert if settings.ec == "expert" else None, context, chunk,
                               keep or previous is not None)
    raw, failed = scored.entries, scored.human_failed
    values = apply_rule(settings, dict(raw.values), raw.progress_m, raw.reference_masked_progress, failed,
                        oncoming_m=raw.oncoming_m)
    scores = CandidateScores(version.name, values, {}, {}, raw.progress_m, raw.reference_masked_progress, failed,
                             scored.human_filter_applied, raw.time_us, raw.states)
    if previous is not None:
        scores = with_extended_comfort(version, scores, previous)
    labels = EntryScores(cache.scene_token, {c: scores.values[c] for c in version.columns}, raw.progress_m,
                         goal_drivable_area_compliance(cache, poses, context), raw.reference_masked_progress, failed,
                         scored.human_filter_applied, previous_scene if previous is not None else None)
    entries = PreviousFrame(raw.states, raw.time_us) if keep else None
    return labels, SceneFrames(entries, scored.expert)


def score_goals(settings: LabelSettings, cache: MetricCache, goals: np.ndarray, *,
                context: ScoringContext | None = None) -> EntryScores:
    """A goal-point vocabulary's labels (goals (K, 1, 3)): the goal DAC, every sub-score NaN (a point has none)."""
    context = context if context is not None else scoring_context(cache)
    k = len(goals)
    nan = np.full(k, np.nan)
    return EntryScores(cache.scene_token, {c: nan for c in settings.version.columns}, nan,
                       goal_drivable_area_compliance(cache, goals, context), float("nan"), (), False, None)


def ec_reference(settings: LabelSettings, frames: SceneFrames, k: int) -> PreviousFrame | None:
    """The frame the next scene's EC compares against under ``settings.ec``, shaped (K, 41, 11) (None: no EC)."""
    if settings.ec == "same-entry":
        return frames.entries
    if settings.ec == "expert" and frames.expert is not None:
        expert = frames.expert.states  # (1, 41, 11)
        return PreviousFrame(np.broadcast_to(expert, (k,) + expert.shape[1:]), frames.expert.time_us)
    return None
