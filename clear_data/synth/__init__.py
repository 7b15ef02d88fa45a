"""Synthetic NAVSIM-format worlds: nuPlan map GeoPackages + OpenScene log pickles, deterministic per seed.

Stages (one module each): network → roads / junctions / areas (maps) → gpkg_writer; lanenet →
actors / bystanders → traffic + pedestrians (10 Hz simulation) → world (2 Hz frames) → log_writer.
The job is ``pipelines.synth.run(SynthConfig(out, logs, seed))``.
"""

from clear_data.synth.gpkg_writer import write_gpkg, write_version_file
from clear_data.synth.lanenet import LaneNet, build_lanenet
from clear_data.synth.log_writer import CompatPickler, build_frames, write_log
from clear_data.synth.maps import build_map
from clear_data.synth.params import LOCATIONS, Location, SynthParams
from clear_data.synth.records import SynthMap
from clear_data.synth.world import simulate_log

__all__ = [
    "LOCATIONS", "CompatPickler", "LaneNet", "Location", "SynthMap", "SynthParams", "build_frames", "build_lanenet",
    "build_map", "simulate_log", "write_gpkg", "write_log", "write_version_file",
]
