"""LogFrames + scene windows → the ingest tables (frames, agents, traffic_lights, scenes)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from clear_data.errors import ConfigError
from clear_data.geometry import absolute_to_relative
from clear_data.navsim.log import AGENT_CLASSES, LogFrames
from clear_data.navsim.scenes import SceneFilter, SceneWindow
from clear_data.tables.codecs import nested
from clear_data.trajectory.maneuvers import classify_maneuvers, maneuver_names

EC_MAX_GAP_S = 0.55  # infer_start_adjacent_mapping (NAVSIM v2)
HUMAN_FUTURE_POSES = 8  # HumanAgent: get_future_trajectory(8)


def frames_table(log: LogFrames) -> pa.Table:
    counts = np.bincount(log.ann_frame, minlength=log.num_frames)
    return pa.table(
        {
            "log_name": pa.array([log.log_name] * log.num_frames, pa.string()),
            "frame_index": pa.array(np.arange(log.num_frames), pa.int64()),
            "frame_token": pa.array(log.token.tolist(), pa.string()),
            "timestamp_us": pa.array(log.timestamp_us, pa.int64()),
            "scene_token_field": pa.array(log.scene_token.tolist(), pa.string()),
            "map_location": pa.array([log.map_location] * log.num_frames, pa.string()),
            "ego2global_translation": nested(log.ego_translation, pa.float64()),
            "ego2global_rotation": nested(log.ego_rotation, pa.float64()),
            "ego_dynamic_state": nested(log.ego_dynamic_state, pa.float64()),
            "ego_pose": nested(log.ego_pose, pa.float64()),
            "ego_velocity": nested(log.ego_velocity, pa.float32()),
            "ego_acceleration": nested(log.ego_acceleration, pa.float32()),
            "driving_command": nested(log.driving_command, pa.int64()),
            "roadblock_ids": pa.array(log.roadblock_ids, pa.list_(pa.string())),
            "num_agents": pa.array(counts, pa.int64()),
            "lidar_path": pa.array(log.lidar_path, pa.string()),
        }
    )


def agents_table(log: LogFrames) -> pa.Table:
    pose, velocity = log.ann_global()
    n = len(log.ann_frame)
    return pa.table(
        {
            "log_name": pa.array([log.log_name] * n, pa.string()),
            "frame_token": pa.array(log.token[log.ann_frame].tolist(), pa.string()),
            "frame_index": pa.array(log.ann_frame, pa.int64()),
            "track_token": pa.array(log.ann_track_token.tolist(), pa.string()),
            "instance_token": pa.array(log.ann_instance_token.tolist(), pa.string()),
            "category": pa.array(log.ann_name.tolist(), pa.string()),
            "is_agent": pa.array(np.isin(log.ann_name, AGENT_CLASSES), pa.bool_()),
            "box": nested(log.ann_box, pa.float64()),
            "velocity": nested(log.ann_velocity, pa.float64()),
            "global_x": pa.array(pose[:, 0], pa.float64()),
            "global_y": pa.array(pose[:, 1], pa.float64()),
            "global_heading": pa.array(pose[:, 2], pa.float64()),
            "global_vx": pa.array(velocity[:, 0], pa.float64()),
            "global_vy": pa.array(velocity[:, 1], pa.float64()),
        }
    )


def traffic_lights_table(log: LogFrames) -> pa.Table:
    frame = np.array([i for i, tl in enumerate(log.traffic_lights) for _ in tl], dtype=np.int64)
    return pa.table(
        {
            "log_name": pa.array([log.log_name] * len(frame), pa.string()),
            "frame_token": pa.array(log.token[frame].tolist(), pa.string()),
            "frame_index": pa.array(frame, pa.int64()),
            "lane_connector_id": pa.array([c for tl in log.traffic_lights for c, _ in tl], pa.string()),
            "is_red": pa.array([r for tl in log.traffic_lights for _, r in tl], pa.bool_()),
        }
    )


def scenes_table(log: LogFrames, windows: list[SceneWindow], scene_filter: SceneFilter) -> pa.Table:
    h, n = scene_filter.num_history_frames, scene_filter.num_frames
    if scene_filter.num_future_frames < HUMAN_FUTURE_POSES:
        raise ConfigError(f"scene filter: scenes need >= {HUMAN_FUTURE_POSES} future frames for the expert trajectory, "
                          f"got {scene_filter.num_future_frames}")
    current = np.array([w.current for w in windows], dtype=np.int64)  # (S,)
    start = current - (h - 1)
    origin = log.ego_pose[current]  # (S, 3)
    hist_idx = start[:, None] + np.arange(h)  # (S, h)
    fut_idx = current[:, None] + 1 + np.arange(HUMAN_FUTURE_POSES)  # (S, 8)
    history = absolute_to_relative(log.ego_pose[hist_idx], origin[:, None, :])
    future = absolute_to_relative(log.ego_pose[fut_idx], origin[:, None, :])
    ts = log.timestamp_us[current]
    prev = []
    for i in range(len(windows)):  # sorted by time within a log: neighbour check only
        ok = i > 0 and 0 < (ts[i] - ts[i - 1]) * 1e-6 <= EC_MAX_GAP_S
        prev.append(windows[i - 1].token if ok else None)
    window_tokens = [log.token[s : s + n].tolist() for s in start]
    speed0 = np.hypot(*log.ego_velocity[current].astype(np.float64).T)  # the stored float32 values
    return pa.table(
        {
            "scene_token": pa.array([w.token for w in windows], pa.string()),
            "log_name": pa.array([log.log_name] * len(windows), pa.string()),
            "map_location": pa.array([log.map_location] * len(windows), pa.string()),
            "timestamp_us": pa.array(ts, pa.int64()),
            "frame_index": pa.array(current, pa.int64()),
            "num_history_frames": pa.array([h] * len(windows), pa.int64()),
            "num_future_frames": pa.array([scene_filter.num_future_frames] * len(windows), pa.int64()),
            "frame_tokens": pa.array(window_tokens, pa.list_(pa.string())),
            "prev_scene_token": pa.array(prev, pa.string()),
            "driving_command": nested(log.driving_command[current], pa.int64()),
            "ego_pose": nested(origin, pa.float64()),
            "ego_velocity": nested(log.ego_velocity[current], pa.float32()),
            "ego_acceleration": nested(log.ego_acceleration[current], pa.float32()),
            "history_poses": nested(history, pa.float64()),
            "history_velocity": nested(log.ego_velocity[hist_idx], pa.float32()),
            "history_acceleration": nested(log.ego_acceleration[hist_idx], pa.float32()),
            "future_poses": nested(future, pa.float64()),
            "roadblock_ids": pa.array([log.roadblock_ids[c] for c in current], pa.list_(pa.string())),
            "maneuver": pa.array(maneuver_names(classify_maneuvers(future, speed0)).tolist(), pa.string()),
        }
    )
