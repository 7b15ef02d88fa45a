"""What a planner may see of a scene: features, ego state and history, the navigation command.

:class:`PlannerScene` is the input type of every planner-visible generator (the CLEAR decoder and
the baselines it is measured against). It has no field for the expert future or the positives, so
a generator typed on it cannot read them — unlike ``drift-pca``'s :class:`OracleScene`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import NoDataError, ShapeError
from clear_data.features.table import features_stage, read_features
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy

EGO_DIM = 13  # vx, vy, ax, ay, then 3 past poses × (x, y, heading)
VELOCITY_SCALE, ACCELERATION_SCALE, POSITION_SCALE = 10.0, 3.0, 10.0  # m/s, m/s², m the ego vector is divided by
COMMANDS = ("left", "straight", "right", "unknown")  # NAVSIM's one-hot driving_command, in order


def ego_vector(velocity: np.ndarray, acceleration: np.ndarray, history: np.ndarray) -> np.ndarray:
    """(2,), (2,), (H, 3) history poses in the current frame (last row = now) → (EGO_DIM,) float32, scaled."""
    past = np.zeros((3, 3))
    rows = np.asarray(history, dtype=np.float64).reshape(-1, 3)[:-1][-3:]  # the 3 frames before now, oldest first
    if len(rows):
        past[3 - len(rows):] = rows
    past[:, :2] /= POSITION_SCALE
    out = np.concatenate([np.asarray(velocity, np.float64) / VELOCITY_SCALE,
                          np.asarray(acceleration, np.float64) / ACCELERATION_SCALE, past.ravel()])
    return out.astype(np.float32)


@dataclass(frozen=True)
class PlannerScene:
    """One scene as the car has it at t = 0."""

    scene_token: str
    features: np.ndarray | None  # (T, D) float16 token grid of the features table (None: a baseline that needs none)
    ego: np.ndarray  # (EGO_DIM,) float32, ego_vector
    command: np.ndarray  # (4,) one-hot, COMMANDS order

    def __post_init__(self) -> None:
        if self.ego.shape != (EGO_DIM,) or self.command.shape != (4,):
            raise ShapeError(f"scene {self.scene_token}: ego {self.ego.shape} / command {self.command.shape}, "
                             f"want ({EGO_DIM},) / (4,)")

    @property
    def speed(self) -> float:
        """Current ego speed, m/s."""
        return float(np.hypot(*self.ego[:2]) * VELOCITY_SCALE)

    @property
    def command_name(self) -> str:
        return COMMANDS[int(np.argmax(self.command))] if self.command.any() else "unknown"


def read_planner_scenes(dataset: Dataset, split: str, log: str, encoder: str | None = None) -> dict[str, PlannerScene]:
    """token → PlannerScene for one log shard; ``encoder`` also joins that encoder's features (a named error
    when the log has none)."""
    scenes = dataset.read_shard("scenes", log, {"split": split},
                                columns=["scene_token", "ego_velocity", "ego_acceleration", "history_poses",
                                         "driving_command"])
    where = f"{dataset.root}: scenes of log {log}"
    velocity = list_array_to_numpy(scenes.column("ego_velocity"), (2,), f"{where}: ego_velocity")
    acceleration = list_array_to_numpy(scenes.column("ego_acceleration"), (2,), f"{where}: ego_acceleration")
    command = list_array_to_numpy(scenes.column("driving_command"), (4,), f"{where}: driving_command").astype(np.float32)
    history = scenes.column("history_poses").to_pylist()
    tokens = scenes.column("scene_token").to_pylist()
    grids = read_features(dataset, encoder, split, log) if encoder else {}
    out = {}
    for i, token in enumerate(tokens):
        if encoder and token not in grids:
            raise NoDataError(f"{dataset.root}: scene {token} of log {log} has no {encoder} features; "
                              f"run `{features_stage(encoder).command}` first")
        out[token] = PlannerScene(token, grids.get(token), ego_vector(velocity[i], acceleration[i], np.asarray(history[i])),
                                  command[i])
    return out

