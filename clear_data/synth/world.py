"""One synthetic log end to end: spawn actors on a location's map, simulate at 10 Hz, sample the
2 Hz frames NAVSIM reads (ego state, route, command, traffic lights, annotations in the ego frame).

Conventions written into the logs:
* ``roadblock_ids``: the roadblocks and roadblock connectors of the ego's planned route from the
  one under its rear axle onwards (the route continues past the end of the log).
* ``driving_command`` one-hot ``[left, straight, right, unknown]``: the turn of the lane
  connector the ego is on, or of the next one when its start is within 40 m; straight otherwise.
* ``traffic_lights``: every lane connector of the intersections within 150 m, ``(fid, is_red)``;
  amber is reported as not red (NAVSIM has no yellow). Each log runs its own junction offsets
  (:mod:`clear_data.synth.timing`), as another time of day would.
* annotated objects: everything within 80 m of the ego, boxes and velocities in the ego frame.
"""

from __future__ import annotations

import datetime as dt
import hashlib
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clear_data.geometry import wrap
from clear_data.synth.actors import spawn_fleet
from clear_data.synth.bystanders import spawn_crowd, spawn_statics
from clear_data.synth.curves import unit
from clear_data.synth.lanenet import LaneNet
from clear_data.synth.log_writer import LogContent
from clear_data.synth.params import TURN_LEFT, TURN_RIGHT, SynthParams
from clear_data.synth.records import SynthMap
from clear_data.synth.routes import corridor
from clear_data.synth.timing import plan_log_signals
from clear_data.synth.traffic import EGO, OBSTACLE, Trace, simulate

COMMAND_LOOKAHEAD = 40.0  # m
LIGHTS_RADIUS = 150.0  # m
FRAME_US = 500_000
WAIT_INDEX = 2  # logs i ≡ 2 (mod ego_wait_every) wait at a red light (2: the 3-log test worlds hold one too)


def token(*parts) -> str:
    """16 lowercase hex chars, a pure function of its parts (no clock, no global RNG)."""
    return hashlib.blake2b(repr(parts).encode(), digest_size=8).hexdigest()


def vehicle_poses(net: LaneNet, trace: Trace) -> tuple[np.ndarray, np.ndarray]:
    """Reference-point positions (T, N, 2) and headings (T, N) from (piece, s, d)."""
    piece = np.maximum(trace.piece, 0)
    ref, heading, _ = net.sample(piece, trace.s)
    xy = ref + trace.d[..., None] * unit(heading + np.pi / 2)
    return xy, heading + np.arctan(trace.slope)


def _ego_dynamics(xy: np.ndarray, heading: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """[vx, vy, ax, ay] (T, 4) in the ego frame and yaw rate (T,), differentiated from the 10 Hz path."""
    vel = np.gradient(xy, step, axis=0)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    yaw_rate = np.gradient(np.unwrap(heading), step)
    a_lon = np.gradient(speed, step)
    return np.column_stack([speed, np.zeros_like(speed), a_lon, speed * yaw_rate]), yaw_rate


def _command(net: LaneNet, route: np.ndarray, k: int, s: float) -> str:
    piece = route[k]
    if not net.is_conn[piece] and k + 1 < len(route) and route[k + 1] >= 0 and net.length[piece] - s <= COMMAND_LOOKAHEAD:
        piece = route[k + 1]
    if not net.is_conn[piece]:
        return "straight"
    return {TURN_LEFT: "left", TURN_RIGHT: "right"}.get(int(net.turn[piece]), "straight")


def _route_ids(net: LaneNet, route: np.ndarray, k: int) -> list[str]:
    ids = []
    for p in route[k:]:
        if p < 0:
            break
        value = str(int(net.block_id[p]))
        if not ids or ids[-1] != value:
            ids.append(value)
    return ids


@dataclass(frozen=True)
class _Objects:
    """Every object but the ego at one step, in local map coordinates."""

    pose: np.ndarray  # (K, 3) box centre x, y, heading
    size: np.ndarray  # (K, 3) length, width, height
    velocity: np.ndarray  # (K, 2) global, zero for static objects
    names: list[str]
    tracks: list[str]


def _objects(fleet, names, trace: Trace, xy, heading, crowd, ped_size, statics, track, step: int) -> _Objects:
    alive = trace.active[step] & (fleet.kind != EGO)
    centre = xy[step] + ((fleet.front - fleet.rear) / 2)[:, None] * unit(heading[step])  # reference point → box centre
    pose = np.concatenate([np.column_stack([centre, heading[step]])[alive],
                           np.column_stack([crowd.xy[step], crowd.heading[step]]), statics.pose])
    size = np.concatenate([np.column_stack([fleet.length, fleet.width, fleet.height])[alive], ped_size, statics.size])
    moving = np.concatenate([(fleet.kind != OBSTACLE)[alive], np.ones(len(ped_size), bool), np.zeros(len(statics.names), bool)])
    speed = np.concatenate([trace.v[step][alive], crowd.velocity[step], np.zeros(len(statics.names))])
    velocity = np.where(moving[:, None], speed[:, None] * unit(pose[:, 2]), 0.0)
    cls = [n for n, a in zip(names, alive) if a] + ["pedestrian"] * len(ped_size) + list(statics.names)
    tracks = [track[j] for j in np.flatnonzero(alive)] + track[fleet.n:]
    return _Objects(pose, size, velocity, cls, tracks)


def _in_ego_frame(objects: _Objects, ego: np.ndarray, radius: float):
    """Boxes (n, 7) and velocities (n, 3) of the objects within ``radius`` of the ego, in its frame; their indices."""
    rel = objects.pose[:, :2] - ego[:2]
    keep = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) <= radius)
    c, s = np.cos(ego[2]), np.sin(ego[2])
    local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
    vel = objects.velocity
    local_v = np.column_stack([c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1], np.zeros(len(vel))])
    yaw = wrap(objects.pose[:, 2] - ego[2])
    boxes = np.column_stack([local, objects.size[:, 2] / 2, objects.size, yaw])
    return boxes[keep], local_v[keep], keep


def simulate_log(m: SynthMap, net: LaneNet, lines: list[np.ndarray], seed: int, index: int, frames: int,
                 params: SynthParams) -> LogContent:
    """``lines``: the map's sidewalk walking lines (bystanders.walk_lines)."""
    rng = np.random.default_rng([seed, 1, index])
    warm = int(round(params.warmup_s / params.dt))
    steps = warm + (frames - 1) * params.frame_steps + 1
    duration = steps * params.dt
    waits = params.ego_wait_every > 0 and index % params.ego_wait_every == WAIT_INDEX
    fleet, route, names = spawn_fleet(net, rng, params, duration, waits)
    tree = cKDTree(corridor(net, route, float(fleet.init_s[0]), params.corridor_speed * duration))
    crowd, ped_size = spawn_crowd(m, lines, rng, params, tree, steps)
    statics = spawn_statics(m, lines, rng, params, tree)
    net = plan_log_signals(net, fleet, -params.warmup_s, steps, params.dt, rng, params,
                           (frames - 1) * params.frame_steps * params.dt, waits)
    trace = simulate(net, fleet, -params.warmup_s, steps, params.dt, crowd)
    xy, heading = vehicle_poses(net, trace)

    idx = warm + params.frame_steps * np.arange(frames)  # sim step of each frame
    ego_xy, ego_h = xy[:, 0], heading[:, 0]
    dynamics, yaw_rate = _ego_dynamics(ego_xy, ego_h, params.dt)
    start = dt.datetime(2021, 8, 2, 7, 0, 0, tzinfo=dt.timezone.utc) + dt.timedelta(
        minutes=37 * index + int(rng.integers(0, 30)), seconds=int(rng.integers(0, 60)))
    first_us = int(start.timestamp()) * 1_000_000 + int(rng.integers(0, 1_000_000))
    vehicle = int(rng.integers(12, 50))
    lidar0 = int(rng.integers(0, 3000))
    log_name = f"{start:%Y.%m.%d.%H.%M.%S}_veh-{vehicle:02d}_{lidar0:05d}_{lidar0 + 10 * frames:05d}"
    origin = m.origin
    centres = np.array([np.asarray(i.polygon.centroid.coords[0]) for i in m.intersections])
    conn_fids = np.array([c.fid for c in m.connectors], dtype=np.int64)
    conn_junction = np.array([c.junction for c in m.connectors], dtype=np.int64)
    ped_n = len(ped_size)
    track = [token(seed, index, "track", j) for j in range(fleet.n + ped_n + len(statics.names))]

    content = {key: [] for key in ("tokens", "routes", "commands", "lights", "boxes", "names", "vel", "inst", "track")}
    for f, step in enumerate(idx):
        t = (step - warm) * params.dt
        content["tokens"].append(token(seed, index, "frame", f))
        k, s = int(trace.route_pos[step, 0]), float(trace.s[step, 0])
        content["routes"].append(_route_ids(net, fleet.route[0], k))
        content["commands"].append(_command(net, fleet.route[0], k, s))
        may_enter, _, _ = net.lights(t)
        near = np.flatnonzero(np.hypot(*(centres - ego_xy[step]).T) <= LIGHTS_RADIUS)
        sel = np.flatnonzero(np.isin(conn_junction, near))
        sel = sel[np.argsort(conn_fids[sel], kind="stable")]
        content["lights"].append([(int(conn_fids[c]), bool(~may_enter[net.n_blocks + c])) for c in sel])

        objects = _objects(fleet, names, trace, xy, heading, crowd, ped_size, statics, track, step)
        ego = np.array([ego_xy[step, 0], ego_xy[step, 1], ego_h[step]])
        boxes, vel, keep = _in_ego_frame(objects, ego, params.annotation_radius)
        content["boxes"].append(boxes)
        content["vel"].append(vel)
        content["names"].append([objects.names[j] for j in keep])
        content["track"].append([objects.tracks[j] for j in keep])
        content["inst"].append([token(seed, index, "instance", f, objects.tracks[j]) for j in keep])

    ego_pose = np.column_stack([ego_xy[idx] + origin, wrap(ego_h[idx])])
    return LogContent(
        log_name=log_name, log_token=token(seed, index, "log"), scene_token=token(seed, index, "scene"),
        map_location=m.location, vehicle_name=f"veh-{vehicle:02d}", tokens=content["tokens"],
        timestamps=first_us + FRAME_US * np.arange(frames, dtype=np.int64), ego_pose=ego_pose,
        ego_dynamics=dynamics[idx], yaw_rate=yaw_rate[idx], commands=content["commands"],
        roadblock_ids=content["routes"], traffic_lights=content["lights"], boxes=content["boxes"],
        names=content["names"], velocities=content["vel"], instance_tokens=content["inst"],
        track_tokens=content["track"],
    )
