"""What the BEV raster of each scene of one log draws, read from the log's ingest shards.

Only the current frame and the ``history_frames`` before it are read (agents, traffic lights, ego
poses, the current route): the features describe what the car knows at t = 0.
"""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc

from clear_data.features.bev import BevConfig, SceneView, ego_box, patchify, rasterize
from clear_data.features.table import SceneFeatures
from clear_data.maps.api import MapCache
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy


def _boxes(agents: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """(A, 5) x, y, heading, length, width (global) of agent rows."""
    return np.column_stack([agents["x"][rows], agents["y"][rows], agents["heading"][rows],
                            agents["length"][rows], agents["width"][rows]])


def log_views(dataset: Dataset, split: str, log: str, config: BevConfig) -> list[tuple[str, str, list[str], SceneView]]:
    """(scene_token, map_location, frame tokens drawn (oldest first), view) of every scene of the log."""
    part = {"split": split}
    scenes = dataset.read_shard("scenes", log, part, columns=["scene_token", "map_location", "frame_index",
                                                               "roadblock_ids", "frame_tokens", "num_history_frames"])
    frames = dataset.read_shard("frames", log, part, columns=["frame_index", "ego_pose"])
    agents = dataset.read_shard("agents", log, part, columns=["frame_index", "category", "box", "global_x", "global_y",
                                                               "global_heading"])
    lights = dataset.read_shard("traffic_lights", log, part, columns=["frame_index", "lane_connector_id", "is_red"])

    ego = np.zeros((int(pc.max(frames["frame_index"]).as_py()) + 1, 3))
    ego[frames["frame_index"].to_numpy()] = list_array_to_numpy(frames["ego_pose"], (3,), "frames.ego_pose")
    box = list_array_to_numpy(agents["box"], (7,), "agents.box")  # (A, 7)
    a = {"frame": agents["frame_index"].to_numpy(), "x": agents["global_x"].to_numpy(), "y": agents["global_y"].to_numpy(),
         "heading": agents["global_heading"].to_numpy(), "length": box[:, 3], "width": box[:, 4]}
    categories = np.asarray(agents["category"].to_pylist(), dtype=object)
    by_frame = {int(f): np.flatnonzero(a["frame"] == f) for f in np.unique(a["frame"])}
    empty = np.zeros(0, np.int64)
    light_frame = lights["frame_index"].to_numpy()
    light_id = np.asarray([int(v) for v in lights["lane_connector_id"].to_pylist()], dtype=np.int64)
    light_red = np.asarray(lights["is_red"].to_numpy(zero_copy_only=False), dtype=bool)

    out = []
    for token, location, current, route, window, h in zip(
            *(scenes[k].to_pylist() for k in ("scene_token", "map_location", "frame_index", "roadblock_ids",
                                              "frame_tokens", "num_history_frames"))):
        rows = by_frame.get(current, empty)
        history = []
        for back in range(1, config.history_frames + 1):
            frame = current - back
            if frame < 0:
                break
            history.append(np.concatenate([_boxes(a, by_frame.get(frame, empty)), ego_box(ego[frame])]))
        at_t = light_frame == current
        view = SceneView(ego_pose=ego[current], route_blocks=list(route), agents=_boxes(a, rows),
                         categories=list(categories[rows]), history=history,
                         red=light_id[at_t & light_red].tolist(), green=light_id[at_t & ~light_red].tolist())
        drawn = window[max(h - 1 - len(history), 0):h]
        out.append((token, location, drawn, view))
    return out


def bev_features(dataset: Dataset, split: str, log: str, config: BevConfig, maps: MapCache) -> list[SceneFeatures]:
    """The BEV token grid (T, C·patch²) of every scene of one log, values in [0, 1] as float16."""
    return [SceneFeatures(token, drawn, (patchify(rasterize(view, maps.get(location), config), config.patch)
                                         / 255.0).astype("float16"))
            for token, location, drawn, view in log_views(dataset, split, log, config)]
