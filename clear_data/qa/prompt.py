"""The scene prompt: a text description of what the ego perceives now, without any answer.

It is the stand-in for the camera image a vision-language model would get, and it is the one
text the fine-tuned LLM reads per scene for its hidden states (``llm_features``): every QA pair of
a scene is asked after it, and the hidden-state extraction feeds it alone. It holds only what is
known at the current frame —

* the ego: speed, longitudinal acceleration, NAVSIM's driving command, the past poses;
* the traffic lights in view: the stop line (start) of every lane connector with a light entry
  in the current frame, ``lights_behind_m`` behind to ``lights_ahead_m`` ahead, within
  ``lights_lateral_m`` sideways and facing the ego's direction, with its movement (left /
  straight / right / u-turn, from the connector's heading change) and state;
* the objects: the ``max_objects`` nearest boxes of the current frame within ``objects_radius_m``
  (category, position, speed);

and never the route, the expert future, or which light governs the ego: those are what the
questions ask. Coordinates are metres in the current rear-axle frame (x forward, y left), as
NAVSIM's; numbers are rounded to 0.1 m, 0.1 m/s and 0.01 rad. ``PROMPT_VERSION`` names this
layout; bump it whenever the text changes.

:class:`PromptView` shortens a stored prompt for an LLM that is slow per token (the tiny model
trains on two CPU cores): it drops the constant header line, the objects behind the rear axle
(``x < 0``: no question asks about them — the lead vehicle, the VRUs and the most influential
object are all ahead of the front bumper) and keeps at most ``max_objects`` of the rest (the
list is nearest first). It reads the text back (:func:`view_prompt`), so it works on any ``qa``
table of this layout without rerunning the stage; the default view is the identity.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from clear_data.errors import ConfigError, SchemaError
from clear_data.geometry import absolute_to_relative, wrap
from clear_data.qa.config import QaConfig
from clear_data.qa.context import QaMap, SceneObservation
from clear_data.qa.text import fmt

PROMPT_VERSION = 1
COMMANDS = ("turn left", "go straight", "turn right", "unknown")  # NAVSIM driving_command one-hot order
HEADER = "Driving scene. Positions are metres in the ego frame (x forward, y left, from the rear axle)."
OBJECTS = "Objects (category, x, y, speed m/s): "
_OBJECT = re.compile(r"(?P<category>[a-z_]+) \((?P<x>-?\d+(?:\.\d+)?), -?\d+(?:\.\d+)?, \d+(?:\.\d+)?\)")


def command_name(one_hot: np.ndarray) -> str:
    one_hot = np.asarray(one_hot)
    return COMMANDS[int(np.argmax(one_hot))] if one_hot.size == 4 and one_hot.max() > 0 else COMMANDS[3]


def movement(turn: float, config: QaConfig) -> str:
    if abs(turn) > config.u_turn_rad:
        return "u-turn"
    return "left" if turn > config.turn_rad else "right" if turn < -config.turn_rad else "straight"


def lights_in_view(obs: SceneObservation, qmap: QaMap, config: QaConfig) -> list[tuple[float, float, str, str]]:
    """(x, y, movement, state) of the lights the prompt lists, nearest first."""
    known = np.flatnonzero(np.isin(qmap.conn_ids, list(obs.lights)) & np.isfinite(qmap.conn_start[:, 2]))
    if not len(known):
        return []
    start = absolute_to_relative(qmap.conn_start[known], obs.ego_pose)  # (L, 3)
    keep = ((start[:, 0] >= -config.lights_behind_m) & (start[:, 0] <= config.lights_ahead_m)
            & (np.abs(start[:, 1]) <= config.lights_lateral_m) & (np.abs(wrap(start[:, 2])) <= config.lights_facing_rad))
    entries = {(fmt(start[i, 0], 1), fmt(start[i, 1], 1), movement(float(qmap.conn_turn[known[i]]), config),
                "red" if obs.lights[str(qmap.conn_ids[known[i]])] else "green"): float(np.hypot(*start[i, :2]))
               for i in np.flatnonzero(keep)}
    ranked = sorted(entries, key=lambda e: (entries[e], e))[:config.max_lights]
    return [(float(x), float(y), m, s) for x, y, m, s in ranked]


def objects_in_view(obs: SceneObservation, config: QaConfig) -> list[tuple[str, float, float, float]]:
    """(category, x, y, speed) of the nearest boxes, nearest first (track token breaks ties)."""
    box = obs.agent_box
    dist = np.hypot(box[:, 0], box[:, 1])
    rows = np.flatnonzero(dist <= config.objects_radius_m)
    rows = rows[np.lexsort((obs.agent_track.astype(str)[rows], dist[rows]))][:config.max_objects]
    speed = np.hypot(obs.agent_velocity[:, 0], obs.agent_velocity[:, 1])
    return [(str(obs.agent_category[i]), float(box[i, 0]), float(box[i, 1]), float(speed[i])) for i in rows]


def scene_prompt(obs: SceneObservation, qmap: QaMap, config: QaConfig) -> str:
    """The scene description (see the module docstring); pure: same observation, same text."""
    speed = float(np.hypot(*obs.ego_velocity[:2]))
    lines = [HEADER,
             f"Ego: speed {fmt(speed, 1)} m/s, acceleration {fmt(obs.ego_acceleration[0], 1)} m/s^2, "
             f"command: {command_name(obs.driving_command)}."]
    past = obs.history[:-1]  # the last history pose is the current one (zero)
    if len(past):
        times = ", ".join(f"{fmt(-0.5 * (len(past) - i), 1)} s" for i in range(len(past)))
        poses = " ".join(f"({fmt(p[0], 1)}, {fmt(p[1], 1)}, {fmt(p[2], 2)})" for p in past)
        lines.append(f"Past poses (x, y, heading) at {times}: {poses}.")
    lights = lights_in_view(obs, qmap, config)
    lines.append("Traffic lights (x, y, movement, state): "
                 + (" ".join(f"({fmt(x, 1)}, {fmt(y, 1)}, {m}, {s})" for x, y, m, s in lights) if lights else "none") + ".")
    objects = objects_in_view(obs, config)
    lines.append(OBJECTS
                 + ("; ".join(f"{c} ({fmt(x, 1)}, {fmt(y, 1)}, {fmt(v, 1)})" for c, x, y, v in objects) if objects else "none")
                 + ".")
    return "\n".join(lines)


@dataclass(frozen=True)
class PromptView:
    """What of a stored prompt an LLM reads (see the module docstring); the default keeps all of it."""

    header: bool = True  # keep the constant first line (HEADER)
    objects_behind: bool = True  # keep objects whose centre is behind the rear axle (x < 0)
    max_objects: int | None = None  # keep at most this many objects (nearest first); None: all listed

    def __post_init__(self) -> None:
        if self.max_objects is not None and (not isinstance(self.max_objects, int) or self.max_objects < 0):
            raise ConfigError(f"prompt view: max_objects must be a non-negative integer or None, got {self.max_objects!r}")

    @property
    def identity(self) -> bool:
        return self.header and self.objects_behind and self.max_objects is None


def view_prompt(prompt: str, view: PromptView) -> str:
    """``prompt`` (this module's layout, ``PROMPT_VERSION``) as ``view`` shows it; a text of another
    layout is a :class:`~clear_data.errors.SchemaError`."""
    if view.identity:
        return prompt
    lines = prompt.split("\n")
    if lines[0] != HEADER or not lines[-1].startswith(OBJECTS) or not lines[-1].endswith("."):
        raise SchemaError(f"prompt view: not a layout-{PROMPT_VERSION} scene prompt: {prompt[:80]!r}…")
    body = lines[-1][len(OBJECTS):-1]
    objects = [] if body == "none" else body.split("; ")
    matches = [_OBJECT.fullmatch(o) for o in objects]
    if not all(matches):
        raise SchemaError(f"prompt view: unreadable objects line {lines[-1][:80]!r}…")
    kept = [o for o, m in zip(objects, matches) if view.objects_behind or float(m["x"]) >= 0.0]
    if view.max_objects is not None:
        kept = kept[:view.max_objects]
    lines[-1] = OBJECTS + ("; ".join(kept) if kept else "none") + "."
    return "\n".join(lines if view.header else lines[1:])
