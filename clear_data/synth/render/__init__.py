"""Camera images of the synthetic world: a small numpy + Pillow rasteriser, no GPU, no torch.

For one log frame and one camera it paints sky, ground, the map's road surfaces and paint,
raised sidewalks, every annotated box and the signal hardware with the frame's lamp states,
through exactly the camera chain the log describes (map local → global → ego → lidar → camera →
pixels; camera.py), so NAVSIM's own projection of lidar-frame points lands on the same pixels.

Modules, one job each: camera (transforms, intrinsics), clip (frustum clipping), background (sky,
ground, haze), polygons (packed flat polygons), surfaces / markings (ground layers of a map),
solids (boxes, shading), signals (signal hardware, lamps), scene (per-map cache), raster (filling),
frame (render_frame, write_log_images).
"""

from clear_data.synth.render.camera import NATIVE_SIZE, camera_model, scaled_intrinsic, with_image_size
from clear_data.synth.render.frame import FRONT_CAMERAS, render_arrays, render_frame, write_log_images

__all__ = ["FRONT_CAMERAS", "NATIVE_SIZE", "camera_model", "render_arrays", "render_frame", "scaled_intrinsic",
           "with_image_size", "write_log_images"]
