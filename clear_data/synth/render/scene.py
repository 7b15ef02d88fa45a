"""What of a map is drawn, prepared once per map and reused for every frame and camera.

The map is static, so its ground polygons (surfaces + paint, in painter's order) and its signal
hardware are built once; frames only add their own boxes and lamp states. The cache is keyed by
the map object's identity (a SynthMap holds arrays, so it is not hashable) and holds it weakly.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

from clear_data.synth.records import SynthMap
from clear_data.synth.render.markings import add_crosswalks, add_lane_lines, add_stop_lines
from clear_data.synth.render.polygons import PolygonBuilder, PolygonSet
from clear_data.synth.render.signals import SignalProps, build_signals
from clear_data.synth.render.surfaces import add_roads, add_sidewalks


@dataclass(frozen=True)
class MapScene:
    ground: PolygonSet  # map-local, draw order: areas, asphalt, paint, kerb faces, sidewalk tops
    signals: SignalProps


def build_scene(m: SynthMap) -> MapScene:
    builder = PolygonBuilder()
    add_roads(builder, m)
    add_lane_lines(builder, m)
    add_stop_lines(builder, m)
    add_crosswalks(builder, m)
    add_sidewalks(builder, m)
    return MapScene(builder.build(), build_signals(m))


_CACHE: dict[int, tuple[weakref.ref, MapScene]] = {}


def scene_of(m: SynthMap) -> MapScene:
    """The (cached) scene of map ``m``."""
    hit = _CACHE.get(id(m))
    if hit is not None and hit[0]() is m:
        return hit[1]
    scene = build_scene(m)
    key = id(m)
    _CACHE[key] = (weakref.ref(m, lambda _ref, key=key: _CACHE.pop(key, None)), scene)
    return scene
