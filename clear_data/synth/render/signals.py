"""Traffic-signal hardware at every signalled approach, and its lamps lit from the frame's log.

One mast arm per approach lane group: a pole on the kerb side at the stop line, an arm across the
lanes, and over each lane one head per lane connector leaving it (left turn leftmost). A head
carries three lamps (red, amber, green) on the face the approaching traffic sees. The state comes
only from the frame's ``traffic_lights`` ``(connector fid, is_red)``: red lit when red, green lit
otherwise (the logs report amber as not red, so amber is never lit); a connector the frame does
not list (beyond 150 m) shows all lamps dark.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.synth.params import TURN_LEFT, TURN_RIGHT
from clear_data.synth.records import SynthMap
from clear_data.synth.render import palette
from clear_data.synth.render.solids import Solids, box_corners

POLE_SIZE, POLE_HEIGHT, POLE_OUTSIDE = 0.22, 5.8, 0.7  # m; the pole stands this far outside the kerb
ARM_SIZE, ARM_Z = 0.18, 5.6  # m: arm cross-section and centre height
HEAD_LENGTH, HEAD_WIDTH, HEAD_HEIGHT, HEAD_Z = 0.3, 0.36, 0.9, 5.0  # m (HEAD_Z: centre height)
HEAD_SPACING = 0.55  # m between heads over one lane
STOP_STATION = 0.35  # m before the lane end: over the stop bar
LAMP_HALF, LAMP_PITCH = 0.1, 0.28  # m: half size of a lamp, vertical distance between lamps
LAMPS = ("red", "amber", "green")  # top to bottom
REACH = 180.0  # m: hardware farther from the camera is not drawn
_ORDER = {TURN_LEFT: 0, TURN_RIGHT: 2}  # straight = 1


@dataclass(frozen=True)
class SignalProps:
    """Static signal hardware of one map (map-local metres) and which connector each head shows."""

    solids: Solids  # poles, arms and heads; decals = 3 lamps per head, in LAMPS order, colours dark
    centres: np.ndarray  # (N, 2) of each box, for distance culling
    lamp_connector: np.ndarray  # (M,) int64 connector fid of each lamp's head
    lamp_kind: np.ndarray  # (M,) int64 index into LAMPS


def build_signals(m: SynthMap) -> SignalProps:
    boxes, colours, lamps, owner, connector, kind = [], [], [], [], [], []
    by_block: dict[int, list] = {}
    for c in m.connectors:
        by_block.setdefault(c.from_block, []).append(c)
    for b in sorted(by_block):
        block = m.roadblocks[b]
        s = block.ref.length - STOP_STATION
        (x, y), heading = (np.asarray(v) for v in block.ref.frame(np.array(s)))
        heading = float(heading)
        kerb = block.left_edge + POLE_OUTSIDE if m.left_hand else block.right_edge - POLE_OUTSIDE
        heads = []  # (lateral offset, connector fid)
        for index in sorted({c.from_index for c in by_block[b]}):
            lane = block.lanes[index]
            here = sorted((c for c in by_block[b] if c.from_index == index),
                          key=lambda c: (_ORDER.get(c.turn, 1), c.fid))
            for k, c in enumerate(here):
                heads.append((lane.offset + ((len(here) - 1) / 2 - k) * HEAD_SPACING, c.fid))
        far = max((q for q, _ in heads), key=lambda q: abs(q - kerb))
        span_end = far + np.sign(far - kerb) * HEAD_WIDTH
        normal = np.array([-np.sin(heading), np.cos(heading)])  # lateral (left) unit vector
        origin = np.array([x, y])

        def at(q: float) -> np.ndarray:
            return origin + q * normal

        boxes.append([*at(kerb), POLE_HEIGHT / 2, POLE_SIZE, POLE_SIZE, POLE_HEIGHT, heading])
        colours.append(palette.POLE)
        boxes.append([*at((kerb + span_end) / 2), ARM_Z, ARM_SIZE, abs(span_end - kerb), ARM_SIZE, heading])
        colours.append(palette.POLE)
        back = -np.array([np.cos(heading), np.sin(heading)])  # toward the approaching traffic
        for q, fid in heads:
            boxes.append([*at(q), HEAD_Z, HEAD_LENGTH, HEAD_WIDTH, HEAD_HEIGHT, heading])
            colours.append(palette.SIGNAL_HEAD)
            face = at(q) + back * (HEAD_LENGTH / 2 + 0.01)
            for k, lamp in enumerate(LAMPS):
                z = HEAD_Z + (1 - k) * LAMP_PITCH
                corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
                lamps.append([[*(face + du * LAMP_HALF * normal), z + dz * LAMP_HALF] for du, dz in corners])
                owner.append(len(boxes) - 1)
                connector.append(fid)
                kind.append(k)
    n = len(boxes)
    box_array = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    dark = np.array([palette.LAMP_DARK[LAMPS[k]] for k in kind], dtype=np.uint8).reshape(-1, 3)
    solids = Solids(box_corners(box_array), np.array(colours, dtype=np.uint8).reshape(-1, 3),
                    -np.arange(1, n + 1, dtype=np.int64), np.array(lamps, dtype=np.float64).reshape(-1, 4, 3),
                    dark, np.array(owner, dtype=np.int64))
    return SignalProps(solids, box_array[:, :2], np.array(connector, dtype=np.int64), np.array(kind, dtype=np.int64))


def lamp_colours(props: SignalProps, traffic_lights) -> np.ndarray:
    """Lamp colours (M, 3) for one frame's ``traffic_lights`` [(connector fid, is_red), …]."""
    status = {int(fid): bool(red) for fid, red in traffic_lights}
    colours = props.solids.decal_colours.copy()
    for m, (fid, k) in enumerate(zip(props.lamp_connector.tolist(), props.lamp_kind.tolist())):
        if fid not in status:
            continue
        lit = LAMPS[k] == ("red" if status[fid] else "green")
        if lit:
            colours[m] = palette.LAMP_LIT[LAMPS[k]]
    return colours
