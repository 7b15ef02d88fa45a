"""Road-network topology: a jittered grid of nodes, some edges dropped, roads smoothed through bends.

Nodes of degree ≥ 3 become junctions (signalled intersections); nodes of degree 2 are bends
that a road passes through without stopping. A *chain* is one road between two junctions:
one centreline from the mouth of the first junction to the mouth of the second, carrying a
roadblock in each direction. Every node keeps degree ≥ 2, so a route never dead-ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.synth.curves import RefLine, quintic, resample, unit
from clear_data.synth.params import SynthParams

MOUTH_STRAIGHT = 22.0  # m of straight road kept at each mouth (stop lines, carpark, crosswalk alignment)


@dataclass(frozen=True)
class Arm:
    chain: int
    at_start: bool  # the chain's centreline starts at this junction
    angle: float  # direction from the junction centre out along the road


@dataclass(frozen=True)
class Junction:
    node: int
    center: np.ndarray  # (2,)
    mouth: float  # m from the centre to where the lanes end
    arms: tuple[Arm, ...]  # counter-clockwise by angle


@dataclass(frozen=True)
class Chain:
    index: int
    junction_a: int  # index into Network.junctions (start of the centreline)
    junction_b: int
    ref: RefLine  # centreline, mouth(a) → mouth(b)
    lanes_ab: int  # lanes driving a → b (right of the centreline; left in left-hand traffic)
    lanes_ba: int
    lane_width: float
    shoulder: float  # extra width of each direction's kerb lane
    speed_limit: float  # m/s
    sidewalk: float  # m


@dataclass(frozen=True)
class Network:
    chains: tuple[Chain, ...]
    junctions: tuple[Junction, ...]
    left_hand: bool


def _grid_edges(nx: int, ny: int) -> list[tuple[int, int]]:
    edges = []
    for j in range(ny):
        for i in range(nx):
            n = j * nx + i
            if i + 1 < nx:
                edges.append((n, n + 1))
            if j + 1 < ny:
                edges.append((n, n + nx))
    return edges


def _connected(n: int, edges: list[tuple[int, int]]) -> bool:
    adj = [[] for _ in range(n)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen, stack = {0}, [0]
    while stack:
        for m in adj[stack.pop()]:
            if m not in seen:
                seen.add(m)
                stack.append(m)
    return len(seen) == n


def _drop_edges(rng, n: int, edges: list[tuple[int, int]], p: float) -> list[tuple[int, int]]:
    original = list(edges)
    edges = list(edges)
    for k in rng.permutation(len(original)):
        if rng.random() >= p:
            continue
        trial = [x for x in edges if x != original[k]]
        deg = np.bincount(np.array(trial).ravel(), minlength=n)
        if deg.min() >= 2 and (deg >= 3).sum() >= 2 and _connected(n, trial):
            edges = trial
    return edges


def _walk_chains(edges, degree) -> list[list[int]]:
    """Node sequences junction → bends → junction, each edge used once, deterministic order."""
    adj: dict[int, list[int]] = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    used: set[tuple[int, int]] = set()
    chains = []
    for start in sorted(adj):
        if degree[start] < 3:
            continue
        for nb in sorted(adj[start]):
            if (min(start, nb), max(start, nb)) in used:
                continue
            seq, cur = [start], nb
            used.add((min(start, nb), max(start, nb)))
            while degree[cur] == 2:
                seq.append(cur)
                nxt = next(m for m in adj[cur] if (min(cur, m), max(cur, m)) not in used)
                used.add((min(cur, nxt), max(cur, nxt)))
                cur = nxt
            seq.append(cur)
            chains.append(seq)
    return chains


def _smooth(points: np.ndarray, params: SynthParams) -> RefLine:
    """Polyline (M, 2) mouth → waypoints → mouth into a G2 centreline with quintic bends."""
    seg = np.diff(points, axis=0)
    seg_len = np.hypot(*seg.T)
    seg_dir = np.arctan2(seg[:, 1], seg[:, 0])
    avail = seg_len.copy()
    avail[0] -= MOUTH_STRAIGHT
    avail[-1] -= MOUTH_STRAIGHT
    dense = [points[:1]]
    for i in range(1, len(points) - 1):
        phi = float(np.arctan2(np.sin(seg_dir[i] - seg_dir[i - 1]), np.cos(seg_dir[i] - seg_dir[i - 1])))
        if abs(phi) < np.deg2rad(1.0):
            dense.append(points[i:i + 1])
            continue
        radius = 1.4 * params.bend_tangent if abs(phi) > np.pi / 4 else 140.0
        t = radius * np.tan(abs(phi) / 2)
        limit_in = avail[i - 1] * (1.0 if i - 1 == 0 else 0.45)
        limit_out = avail[i] * (1.0 if i == len(seg) - 1 else 0.45)
        t = max(2.0, min(t, limit_in, limit_out))
        a = points[i] - t * unit(seg_dir[i - 1])
        b = points[i] + t * unit(seg_dir[i])
        chord = float(np.hypot(*(b - a)))
        dense.append(quintic(a, chord * unit(seg_dir[i - 1]), b, chord * unit(seg_dir[i]), 120))
    dense.append(points[-1:])
    return resample(np.concatenate(dense), 1.0)


def build_network(rng: np.random.Generator, params: SynthParams, left_hand: bool) -> Network:
    nx = int(rng.integers(params.grid_x[0], params.grid_x[1] + 1))
    ny = int(rng.integers(params.grid_y[0], params.grid_y[1] + 1))
    sx, sy = rng.uniform(*params.spacing, size=2)
    gx, gy = np.meshgrid(np.arange(nx) * sx, np.arange(ny) * sy)
    nodes = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-1, 1, (nx * ny, 2)) * params.node_jitter
    edges = _drop_edges(rng, nx * ny, _grid_edges(nx, ny), params.drop_edge_p)
    degree = np.bincount(np.array(edges).ravel(), minlength=nx * ny)
    wiggle = {}
    for a, b in edges:  # lateral mid-point offsets: gentle S-curves between junctions (bends keep their room)
        if rng.random() < params.wiggle_p and degree[a] >= 3 and degree[b] >= 3:
            d = nodes[b] - nodes[a]
            normal = np.array([-d[1], d[0]]) / np.hypot(*d)
            wiggle[(a, b)] = (nodes[a] + nodes[b]) / 2 + normal * rng.uniform(*params.wiggle) * rng.choice([-1, 1])
    node_seqs = _walk_chains(edges, degree)

    junction_nodes = [int(n) for n in np.flatnonzero(degree >= 3)]
    jindex = {n: k for k, n in enumerate(junction_nodes)}
    polylines, dims = [], []
    for seq in node_seqs:
        pts = [nodes[seq[0]]]
        for a, b in zip(seq[:-1], seq[1:]):
            if (a, b) in wiggle:
                pts.append(wiggle[(a, b)])
            elif (b, a) in wiggle:
                pts.append(wiggle[(b, a)])
            pts.append(nodes[b])
        polylines.append(np.array(pts))
        lanes = rng.choice([1, 2, 3], size=2, p=params.lanes_p)
        limits = params.speed_limits_sg if left_hand else params.speed_limits_us
        dims.append((int(lanes[0]), int(lanes[1]), float(rng.uniform(*params.lane_width)),
                     float(rng.uniform(*params.shoulder)), float(rng.choice(limits)),
                     float(rng.uniform(*params.sidewalk_width))))

    # arms and mouth distances
    arms: dict[int, list[Arm]] = {n: [] for n in junction_nodes}
    half_width: dict[int, float] = {n: 0.0 for n in junction_nodes}
    for c, (seq, pts) in enumerate(zip(node_seqs, polylines)):
        hw = max(dims[c][0], dims[c][1]) * dims[c][2] + dims[c][3] + dims[c][5]
        for at_start, node, nxt in ((True, seq[0], pts[1]), (False, seq[-1], pts[-2])):
            d = nxt - nodes[node]
            arms[node].append(Arm(c, at_start, float(np.arctan2(d[1], d[0]))))
            half_width[node] = max(half_width[node], hw)
    junctions = []
    for n in junction_nodes:
        ordered = tuple(sorted(arms[n], key=lambda a: a.angle))
        angles = np.array([a.angle for a in ordered])
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
        alpha = float(np.clip(gaps.min(), np.deg2rad(60), np.pi / 2))
        mouth = half_width[n] * (1 / np.sin(alpha) + 1 / np.tan(alpha)) + params.corner_margin
        junctions.append(Junction(n, nodes[n].copy(), float(mouth), ordered))

    chains = []
    for c, (seq, pts) in enumerate(zip(node_seqs, polylines)):
        ja, jb = jindex[seq[0]], jindex[seq[-1]]
        pts = pts.copy()
        pts[0] = pts[0] + junctions[ja].mouth * unit(np.arctan2(*(pts[1] - pts[0])[::-1]))
        pts[-1] = pts[-1] + junctions[jb].mouth * unit(np.arctan2(*(pts[-2] - pts[-1])[::-1]))
        n_ab, n_ba, width, shoulder, limit, sidewalk = dims[c]
        chains.append(Chain(c, ja, jb, _smooth(pts, params), n_ab, n_ba, width, shoulder, limit, sidewalk))
    return Network(tuple(chains), tuple(junctions), left_hand)
