"""The metric cache's ground-truth observation: 2 Hz annotations interpolated to 10 Hz (spec §5).

Float order follows ``MetricCacheProcessor._interpolate_gt_observation`` exactly (the same
``arange`` time grids, SciPy linear interpolation, per-token ``np.unwrap``), because a box edge
that moves by one ulp can flip a collision or TTC verdict.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from clear_data.errors import SceneError, ShapeError
from clear_data.geometry import wrap
from clear_data.pdm.records import Observation, SceneInputs
from clear_data.pdm.spatial.path import interp_linear

# nuPlan TrackedObjectType values: TrackedObjects sorts each frame by them (stable)
TYPE_VALUE = {"vehicle": 0, "pedestrian": 1, "bicycle": 2, "traffic_cone": 3, "barrier": 4, "czone_sign": 5,
              "generic_object": 6, "ego": 7}
RED_LIGHT_TOKEN = "red_light"

_SAMPLE_STEP_S = 0.5  # annotation rate of the logs
_INTERP_STEP_S = 0.1


def no_red_lights(num_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(0, dtype=object), np.zeros(0, dtype=object), np.zeros((num_steps, 0), dtype=bool)


def red_lights_from_status(statuses: Sequence[Sequence[tuple[str, bool]]], connector_polygons: Mapping[str, object],
                           num_steps: int, hold: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Red lights on the given lane connectors: index t shows the status of ``statuses[t // hold]``.

    ``connector_polygons`` maps route lane-connector ids to their polygons; lights on other
    connectors are dropped, as PDM's ``_get_traffic_light_geometries`` does. Returns tokens (R,),
    polygons (R,) and presence (num_steps, R). v2 GT: hold 5; PDM-Closed: one status, hold ≥ num_steps.
    """
    tokens: list[str] = []
    polygons: list[object] = []
    column: dict[str, int] = {}
    steps_of: list[list[int]] = []
    for t in range(num_steps):
        i = t // hold
        if i >= len(statuses):
            raise ShapeError(f"red_lights_from_status: step {t} needs iteration {i}, got {len(statuses)} statuses")
        for lane_connector_id, is_red in statuses[i]:
            key = str(lane_connector_id)
            if not is_red or key not in connector_polygons:
                continue
            if key not in column:
                column[key] = len(tokens)
                tokens.append(f"{RED_LIGHT_TOKEN}_{key}")
                polygons.append(connector_polygons[key])
                steps_of.append([])
            steps_of[column[key]].append(t)
    present = np.zeros((num_steps, len(tokens)), dtype=bool)
    for r, steps in enumerate(steps_of):
        present[steps, r] = True
    polygon_array = np.empty(len(polygons), dtype=object)
    polygon_array[:] = polygons
    return np.asarray(tokens, dtype=object), polygon_array, present


def gt_observation(scene: SceneInputs, horizon_steps: int = 50,
                   red_lights: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Observation:
    """Boxes at k·0.1 s, k = 0 … horizon_steps (v1: 50 → 51 maps; v2: 40), from iterations 0 … horizon/0.5.

    Tracks seen once are placed unchanged at every step; other tracks exist between their first
    and last sample. ``unique_*`` come from each token's first 10 Hz appearance.
    """
    time_horizon = horizon_steps / 10.0
    sample_s = np.arange(0, (time_horizon * 1 / _SAMPLE_STEP_S) + 1, 1, dtype=float) * _SAMPLE_STEP_S  # (S,)
    iterations = np.arange(0, int(time_horizon / _SAMPLE_STEP_S) + 1, int(_SAMPLE_STEP_S / _SAMPLE_STEP_S))
    times = np.arange(0, int(time_horizon / _INTERP_STEP_S) + 1, 1, dtype=float) * _INTERP_STEP_S  # (T,)
    T = len(times)

    order: list[str] = []
    samples: dict[str, list[tuple[float, int]]] = {}
    for time_s, i in zip(sample_s, iterations):
        if scene.iteration(int(i)) >= len(scene.frame_tokens):
            raise SceneError(scene.token, f"GT observation needs iteration {int(i)}, the scene has "
                                          f"{len(scene.frame_tokens) - scene.num_history_frames} future frames")
        rows = scene.annotations(int(i))
        for name in set(scene.ann_category[rows]):
            if name not in TYPE_VALUE:
                raise SceneError(scene.token, f"unknown object category {name!r} (nuPlan TrackedObjectType)")
        rank = np.array([TYPE_VALUE[c] for c in scene.ann_category[rows]], dtype=np.int64)
        for row in rows[np.argsort(rank, kind="stable")]:
            token = scene.ann_track[row]
            if token not in samples:
                samples[token] = []
                order.append(token)
            samples[token].append((float(time_s), int(row)))

    A = len(order)
    x = np.full((T, A), np.nan)
    y = np.full((T, A), np.nan)
    heading = np.full((T, A), np.nan)
    present = np.zeros((T, A), dtype=bool)
    length, width = np.zeros(A), np.zeros(A)
    is_agent = np.zeros(A, dtype=bool)
    category = np.empty(A, dtype=object)
    unique_heading, unique_speed = np.zeros(A), np.zeros(A)
    for a, token in enumerate(order):
        t_s = np.array([s[0] for s in samples[token]])  # (S_a,)
        rows = np.array([s[1] for s in samples[token]])
        first = rows[0]
        agent = bool(scene.ann_is_agent[first])
        length[a], width[a] = scene.ann_size[first, 0], scene.ann_size[first, 1]
        is_agent[a], category[a] = agent, scene.ann_category[first]
        pose = scene.ann_pose[rows]  # (S_a, 3)
        if t_s[0] == t_s[-1]:  # single sample: the original instance at every step
            x[:, a], y[:, a], heading[:, a] = pose[0, 0], pose[0, 1], pose[0, 2]
            present[:, a] = True
            unique_heading[a] = pose[0, 2]
            unique_speed[a] = np.hypot(*scene.ann_velocity[first]) if agent else 0.0
            continue
        vel = scene.ann_velocity[rows] if agent else np.zeros((len(rows), 2))
        states = np.column_stack([pose[:, 0], pose[:, 1], np.unwrap(pose[:, 2], axis=0), vel])  # (S_a, 5)
        inside = (t_s[0] <= times) & (times <= t_s[-1])  # (T,)
        values = interp_linear(t_s, states, times[inside])  # (T_in, 5)
        x[inside, a], y[inside, a], heading[inside, a] = values[:, 0], values[:, 1], wrap(values[:, 2])
        present[inside, a] = True
        unique_heading[a] = heading[inside, a][0]
        unique_speed[a] = np.hypot(values[0, 3], values[0, 4]) if agent else 0.0

    rl_tokens, rl_polygons, rl_present = red_lights if red_lights is not None else no_red_lights(T)
    if rl_present.shape[0] != T:
        raise SceneError(scene.token, f"red lights cover {rl_present.shape[0]} steps, the observation {T}")
    return Observation(
        tokens=np.asarray(order, dtype=object), present=present, x=x, y=y, heading=heading, length=length,
        width=width, is_agent=is_agent, category=category, unique_heading=unique_heading,
        unique_speed=unique_speed, red_light_tokens=rl_tokens, red_light_polygons=rl_polygons,
        red_light_present=rl_present,
    )
