"""Pedestrians and static objects near the ego's route: sidewalk walkers (many heading for a
crosswalk), people standing, strollers in the carpark; parked cars, cones, barriers, signs, bins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clear_data.synth.params import SynthParams
from clear_data.synth.pedestrians import Crowd, sidewalk_path
from clear_data.synth.records import SynthMap

STATIC_KINDS = (("generic_object", 0.35, (0.8, 0.6, 0.9)), ("barrier", 0.3, (2.0, 0.4, 1.0)),
                ("traffic_cone", 0.25, (0.35, 0.35, 0.7)), ("czone_sign", 0.1, (0.6, 0.3, 1.2)))


@dataclass(frozen=True)
class Statics:
    names: list[str]
    pose: np.ndarray  # (S, 3) global-local (x, y, heading)
    size: np.ndarray  # (S, 3) length, width, height


def _shift(pts: np.ndarray, delta: float) -> np.ndarray:
    """Move a walking line sideways by delta (people do not all walk on the centre line)."""
    if len(pts) < 2:
        return pts
    tangent = np.gradient(pts, axis=0)
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) / np.where(norm > 1e-9, norm, np.inf)[:, None]
    return pts + delta * normal


def walk_lines(m: SynthMap) -> list[np.ndarray]:
    """Every sidewalk's walking line sampled every ~10 m (computed once per map)."""
    out = []
    for w in m.sidewalks:
        s = np.linspace(w.s0, w.s1, max(2, int((w.s1 - w.s0) / 10)))
        out.append(m.chains[w.chain].ref.offset(np.full(len(s), w.offset), s))
    return out


def _near_walks(lines: list[np.ndarray], tree: cKDTree, radius: float) -> list[int]:
    return [k for k, pts in enumerate(lines) if tree.query(pts)[0].min() < radius]


def spawn_crowd(m: SynthMap, lines: list[np.ndarray], rng, params: SynthParams, tree: cKDTree,
                steps: int) -> tuple[Crowd, np.ndarray]:
    """The crowd and each pedestrian's box size (M, 3)."""
    walks = _near_walks(lines, tree, params.spawn_radius)
    parks = [c for c in m.carparks if tree.query(c.aisle)[0].min() < params.spawn_radius]
    paths, speeds = [], []
    n = int(rng.integers(params.pedestrians[0], params.pedestrians[1] + 1)) if walks else 0
    for _ in range(n):
        role = rng.random()
        if role < 0.2 and parks:
            aisle = parks[int(rng.integers(len(parks)))].aisle
            f = rng.uniform(0.1, 0.9)
            start = aisle[0] + f * (aisle[1] - aisle[0])
            pts = np.stack([start, aisle[1], aisle[0]]) if rng.random() < 0.5 else np.stack([start, aisle[0], aisle[1]])
            paths.append((pts, np.full(2, -1)))
            speeds.append(float(rng.uniform(0.8, 1.3)))
            continue
        walk = m.sidewalks[walks[int(rng.integers(len(walks)))]]
        forward = bool(rng.random() < 0.5)
        end = walk.s1 if forward else walk.s0
        if role < 0.35:  # standing
            s = float(rng.uniform(walk.s0, walk.s1))
            pts = m.chains[walk.chain].ref.offset(np.full(2, walk.offset + rng.uniform(-0.35, 0.35)), np.full(2, s))
            paths.append((pts, np.full(1, -1)))
            speeds.append(0.0)
            continue
        if role < 0.75:  # heading for the crossing at the end of this sidewalk
            s = float(end - (1 if forward else -1) * rng.uniform(6.0, 30.0))
        else:
            s = float(rng.uniform(walk.s0, walk.s1))
        s = float(np.clip(s, walk.s0, walk.s1))
        pts, cw = sidewalk_path(m, walk, s, forward, bool(rng.random() < 0.8), rng)
        paths.append((_shift(pts, float(rng.uniform(-0.35, 0.35))), cw))
        speeds.append(float(rng.uniform(1.0, 1.6)))
    sizes = np.column_stack([rng.uniform(0.5, 0.8, len(paths)), rng.uniform(0.5, 0.8, len(paths)),
                             rng.uniform(1.5, 1.9, len(paths))]) if paths else np.zeros((0, 3))
    return Crowd(paths, np.array(speeds), len(m.crosswalks), steps), sizes


def spawn_statics(m: SynthMap, lines: list[np.ndarray], rng, params: SynthParams, tree: cKDTree) -> Statics:
    names, poses, sizes = [], [], []
    for park in m.carparks:  # parked cars in ~60 % of the bays, a barrier and a bin
        if tree.query(park.slots[:, :2])[0].min() > params.spawn_radius + 50:
            continue
        for slot in park.slots:
            if rng.random() < 0.6:
                flip = np.pi if rng.random() < 0.5 else 0.0
                names.append("vehicle")
                poses.append([slot[0], slot[1], slot[2] + flip])
                sizes.append([rng.uniform(4.2, 5.0), rng.uniform(1.75, 2.0), rng.uniform(1.4, 1.8)])
        a, b = park.frontage  # a barrier and a bin along the road edge, clear of the aisle and the bays
        for name, size, f in (("barrier", (2.0, 0.4, 1.0), 0.1), ("generic_object", (0.8, 0.6, 0.9), 0.9)):
            p = a + f * (b - a)
            names.append(name)
            poses.append([p[0], p[1], float(np.arctan2(*(b - a)[::-1]))])
            sizes.append(list(size))
    walks = _near_walks(lines, tree, params.spawn_radius)
    probs = np.array([p for _, p, _ in STATIC_KINDS])
    count = int(rng.integers(params.static_objects[0], params.static_objects[1] + 1)) if walks else 0
    for k in range(count):  # the first three: one of each common kind, then at random
        name, _, size = STATIC_KINDS[k if k < 3 else int(rng.choice(len(STATIC_KINDS), p=probs))]
        walk = m.sidewalks[walks[int(rng.integers(len(walks)))]]
        chain = m.chains[walk.chain]
        s = float(rng.uniform(max(walk.s0, 0.0), min(walk.s1, chain.ref.length)))
        q = walk.offset - np.sign(walk.offset) * (chain.sidewalk / 2 - 0.15)  # at the kerb, clear of walkers
        xy, h = chain.ref.frame(np.array(s))
        p = chain.ref.offset(q, np.array(s))
        heading = float(h) + (np.pi if rng.random() < 0.5 else 0.0)  # aligned with the kerb
        names.append(name)
        poses.append([p[0], p[1], heading])
        sizes.append(list(size))
    return Statics(names, np.array(poses, dtype=np.float64).reshape(-1, 3), np.array(sizes, dtype=np.float64).reshape(-1, 3))
