"""Per-scene inputs of the metric cache (:class:`~clear_data.pdm.records.SceneInputs`), read from the ingest tables of one log."""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc

from clear_data.pdm.records import SceneInputs
from clear_data.tables import Dataset


def _list2d(column, width: int, dtype=np.float64) -> np.ndarray:
    flat = pc.list_flatten(column.combine_chunks()).to_numpy(zero_copy_only=False)
    return np.asarray(flat, dtype=dtype).reshape(-1, width)


def log_scene_inputs(dataset: Dataset, split: str, log_name: str, tokens: set[str] | None = None) -> list[SceneInputs]:
    """SceneInputs of every scene (or of ``tokens``) of one ingested log, in scene order."""
    part = {"split": split}
    scenes = dataset.read_shard("scenes", log_name, part)
    frames = dataset.read_shard("frames", log_name, part)
    agents = dataset.read_shard("agents", log_name, part)
    lights = dataset.read_shard("traffic_lights", log_name, part)

    f_index = {t: i for i, t in enumerate(frames["frame_token"].to_pylist())}
    f_ts = frames["timestamp_us"].to_numpy()
    f_pose = _list2d(frames["ego_pose"], 3)
    f_vel = _list2d(frames["ego_velocity"], 2, np.float32).astype(np.float64)
    f_acc = _list2d(frames["ego_acceleration"], 2, np.float32).astype(np.float64)
    a_frame = agents["frame_index"].to_numpy()
    a_track = np.asarray(agents["track_token"].to_pylist(), dtype=object)
    a_cat = np.asarray(agents["category"].to_pylist(), dtype=object)
    a_agent = agents["is_agent"].to_numpy(zero_copy_only=False)
    a_box = _list2d(agents["box"], 7)
    a_pose = np.column_stack([agents["global_x"].to_numpy(), agents["global_y"].to_numpy(), agents["global_heading"].to_numpy()])
    a_vel = np.column_stack([agents["global_vx"].to_numpy(), agents["global_vy"].to_numpy()])
    l_frame = lights["frame_index"].to_numpy()
    l_id = lights["lane_connector_id"].to_pylist()
    l_red = lights["is_red"].to_pylist()
    per_frame_lights: list[list[tuple[str, bool]]] = [[] for _ in range(frames.num_rows)]
    for f, c, r in zip(l_frame, l_id, l_red):
        per_frame_lights[f].append((c, r))

    out = []
    rows = scenes.to_pylist()
    for row in rows:
        if tokens is not None and row["scene_token"] not in tokens:
            continue
        idx = np.array([f_index[t] for t in row["frame_tokens"]], dtype=np.int64)
        local = np.full(frames.num_rows, -1, dtype=np.int64)
        local[idx] = np.arange(len(idx))
        sel = np.flatnonzero(local[a_frame] >= 0)
        out.append(
            SceneInputs(
                token=row["scene_token"],
                log_name=row["log_name"],
                map_location=row["map_location"],
                num_history_frames=row["num_history_frames"],
                frame_tokens=np.asarray(row["frame_tokens"], dtype=object),
                timestamp_us=f_ts[idx],
                ego_pose=f_pose[idx],
                ego_velocity=f_vel[idx],
                ego_acceleration=f_acc[idx],
                route=list(row["roadblock_ids"]),
                ann_frame=local[a_frame[sel]],
                ann_track=a_track[sel],
                ann_category=a_cat[sel],
                ann_is_agent=a_agent[sel],
                ann_pose=a_pose[sel],
                ann_size=a_box[sel][:, 3:6],
                ann_velocity=a_vel[sel],
                traffic_lights=[per_frame_lights[i] for i in idx],
                future_poses=np.asarray(row["future_poses"], dtype=np.float64),
            )
        )
    return out
