"""Time the synthetic camera renderer: ms per image at 1920 × 1080 (NAVSIM's size) and 480 × 270.

    python -m pipelines.benchmarks.bench_render [--frames 40] [--seed 0] [--profile]

One synthetic log (location 0, 2 Hz) is simulated, then every frame's CAM_F0, CAM_L0 and CAM_R0
are rendered (render_frame) and encoded as the JPEG write_log_images writes (quality 90). The
per-map scene and the per-camera background are built once before timing, as in a real run.
CPU time per image, mean over all images; on the shared 2-core machine CPU time is what counts.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

from pipelines.benchmarks._common import cpu_ms  # noqa: F401  before numpy: per-core timings

# isort: split

import numpy as np  # noqa: E402

from clear_data.synth.bystanders import walk_lines  # noqa: E402
from clear_data.synth.lanenet import build_lanenet  # noqa: E402
from clear_data.synth.log_writer import build_frames  # noqa: E402
from clear_data.synth.maps import build_map  # noqa: E402
from clear_data.synth.params import LOCATIONS, SynthParams  # noqa: E402
from clear_data.synth.render import FRONT_CAMERAS, render_frame, with_image_size  # noqa: E402
from clear_data.synth.render.frame import JPEG_QUALITY, JPEG_SUBSAMPLING  # noqa: E402
from clear_data.synth.render.scene import scene_of  # noqa: E402
from clear_data.synth.world import simulate_log  # noqa: E402

SIZES = ((1920, 1080), (480, 270))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="frames of the log (3 images each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true", help="print the cProfile top 15 at 1920 x 1080")
    args = parser.parse_args()

    params = SynthParams()
    m = build_map(LOCATIONS[0], 0, np.random.default_rng([args.seed, 0, 0]), params)
    frames = build_frames(simulate_log(m, build_lanenet(m), walk_lines(m), args.seed, 0, args.frames, params))
    t = time.process_time()
    scene_of(m)
    print(f"{len(frames)} frames x {len(FRONT_CAMERAS)} cameras; map scene built once in "
          f"{1e3 * (time.process_time() - t):.0f} ms CPU")
    for size in SIZES:
        sized = with_image_size(frames, size)
        for camera in FRONT_CAMERAS:  # backgrounds are cached per camera mounting and size
            render_frame(sized[0], m, camera, size)
        render_s = encode_s = 0.0
        n = 0
        for frame in sized:
            for camera in FRONT_CAMERAS:
                t0 = time.process_time()
                image = render_frame(frame, m, camera, size)
                t1 = time.process_time()
                image.save(io.BytesIO(), format="JPEG", quality=JPEG_QUALITY, subsampling=JPEG_SUBSAMPLING)
                render_s += t1 - t0
                encode_s += time.process_time() - t1
                n += 1
        print(f"{size[0]:>4} x {size[1]:<4}: render {1e3 * render_s / n:6.1f} ms + jpeg {1e3 * encode_s / n:5.1f} ms "
              f"= {1e3 * (render_s + encode_s) / n:6.1f} ms CPU per image ({n} images)")
    if args.profile:
        profile = cProfile.Profile()
        profile.enable()
        for frame in frames:
            for camera in FRONT_CAMERAS:
                render_frame(frame, m, camera, SIZES[0])
        profile.disable()
        pstats.Stats(profile).sort_stats("cumulative").print_stats(15)


if __name__ == "__main__":
    main()
