"""Camera images of the synthetic world (clear_data.synth.render): projection geometry against
NAVSIM's own projection code, sky / road, determinism, near-plane clipping, intrinsics."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import shapely
from PIL import Image

from clear_data.errors import ConfigError
from clear_data.synth.bystanders import walk_lines
from clear_data.synth.lanenet import build_lanenet
from clear_data.synth.log_writer import INTRINSIC, build_frames
from clear_data.synth.maps import build_map
from clear_data.synth.params import LOCATIONS, SynthParams
from clear_data.synth.render import (
    NATIVE_SIZE,
    palette,
    render_arrays,
    render_frame,
    scaled_intrinsic,
    with_image_size,
    write_log_images,
)
from clear_data.synth.render.background import _CACHE as background_cache
from clear_data.synth.render.camera import NEAR, image_intrinsic, quaternion_matrix
from clear_data.synth.render.clip import clip_polygon
from clear_data.synth.render.scene import _CACHE as scene_cache
from clear_data.synth.render.signals import LAMPS, build_signals, lamp_colours
from clear_data.synth.render.solids import box_corners
from clear_data.synth.world import simulate_log

SEED, FRAMES, SMALL = 5, 16, (320, 180)


@pytest.fixture(scope="module")
def world():
    """One location's map and three short logs on it, built the way pipelines/synth.py::_write_one does."""
    params = SynthParams()
    m = build_map(LOCATIONS[0], 0, np.random.default_rng([SEED, 0, 0]), params)
    net, lines = build_lanenet(m), walk_lines(m)
    logs = [build_frames(simulate_log(m, net, lines, SEED, i, FRAMES, params)) for i in range(3)]
    return m, logs


# --- NAVSIM's chain, written out as navsim v1.1 has it -------------------------------------------------------------

def navsim_lidar_to_image(points: np.ndarray, cam: dict, eps: float = 1e-3):
    """navsim/visualization/camera.py::_transform_pcs_to_images (v1.1), lidar-frame points (N, 3)."""
    lidar2cam_r = np.linalg.inv(cam["sensor2lidar_rotation"])
    lidar2cam_t = cam["sensor2lidar_translation"] @ lidar2cam_r.T
    lidar2cam_rt = np.eye(4)
    lidar2cam_rt[:3, :3] = lidar2cam_r.T
    lidar2cam_rt[3, :3] = -lidar2cam_t
    intrinsic = cam["cam_intrinsic"]
    viewpad = np.eye(4)
    viewpad[: intrinsic.shape[0], : intrinsic.shape[1]] = intrinsic
    lidar2img_rt = viewpad @ lidar2cam_rt.T
    cur_pc_xyz = np.concatenate([points, np.ones_like(points)[:, :1]], -1)
    cur_pc_cam = (lidar2img_rt @ cur_pc_xyz.T).T
    in_front = cur_pc_cam[:, 2] > eps
    uv = cur_pc_cam[..., 0:2] / np.maximum(cur_pc_cam[..., 2:3], np.ones_like(cur_pc_cam[..., 2:3]) * eps)
    return uv, in_front, cur_pc_cam[:, 2]


def global_to_ego(frame: dict, points: np.ndarray) -> np.ndarray:
    r = quaternion_matrix(frame["ego2global_rotation"])
    return (points - frame["ego2global_translation"]) @ r


def ego_to_global(frame: dict, points: np.ndarray) -> np.ndarray:
    return points @ quaternion_matrix(frame["ego2global_rotation"]).T + frame["ego2global_translation"]


def ego_to_lidar(frame: dict, points: np.ndarray) -> np.ndarray:
    return (points - frame["lidar2ego_translation"]) @ quaternion_matrix(frame["lidar2ego_rotation"])


def project_global(frame: dict, camera: str, points_global: np.ndarray):
    """global → ego → lidar → camera → pixels, the last step by NAVSIM's code."""
    return navsim_lidar_to_image(ego_to_lidar(frame, global_to_ego(frame, points_global)), frame["cams"][camera])


def without_boxes(frame: dict, boxes=None, names=()) -> dict:
    out = copy.copy(frame)
    anns = dict(frame["anns"])
    anns["gt_boxes"] = np.zeros((0, 7)) if boxes is None else np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    anns["gt_names"] = np.array(list(names), dtype=str) if names else np.zeros(0, dtype="<U1")
    out["anns"] = anns
    return out


# --- (a) projection geometry -----------------------------------------------------------------------------------

def _visible_agent(frame: dict, camera: str, size):
    """(index, pixel, corner pixels) of the largest agent box whose centre NAVSIM projects into the image
    and that no other box can cover there; None if no box qualifies."""
    boxes = frame["anns"]["gt_boxes"]
    names = list(frame["anns"]["gt_names"])
    if not len(boxes):
        return None
    corners = box_corners(boxes)  # (N, 8, 3) ego frame
    flat = ego_to_global(frame, corners.reshape(-1, 3))
    uv, front, depth = project_global(frame, camera, flat)
    uv, front, depth = uv.reshape(-1, 8, 2), front.reshape(-1, 8), depth.reshape(-1, 8)
    centre_uv, centre_front, centre_depth = project_global(frame, camera, ego_to_global(frame, boxes[:, :3]))
    w, h = size
    best = None
    for i in range(len(boxes)):
        if names[i] not in ("vehicle", "bicycle", "pedestrian") or not front[i].all() or depth[i].min() < 3.0:
            continue
        u, v = centre_uv[i]
        lo, hi = uv[i].min(axis=0), uv[i].max(axis=0)
        if not (lo[0] > 2 and lo[1] > 2 and hi[0] < w - 2 and hi[1] < h - 2):
            continue  # wholly inside the image, so its silhouette can be compared
        area = float(np.prod(hi - lo))
        if area < 30:
            continue
        covered = False
        for j in range(len(boxes)):
            if j == i or not front[j].any():
                continue
            jlo, jhi = uv[j].min(axis=0) - 1, uv[j].max(axis=0) + 1
            overlaps = jlo[0] <= hi[0] and jhi[0] >= lo[0] and jlo[1] <= hi[1] and jhi[1] >= lo[1]
            if overlaps and depth[j].min() < depth[i].max():
                covered = True
                break
        if not covered and (best is None or area > best[0]):
            best = (area, i, (int(u), int(v)), uv[i])
    return None if best is None else best[1:]


@pytest.mark.parametrize("size", [SMALL, NATIVE_SIZE])
def test_agent_centre_lands_on_its_colour(world, size):
    m, logs = world
    found = None
    for frames in logs:
        frames = with_image_size(frames, size)  # the log describes the image actually written
        for frame in frames:
            agent = _visible_agent(frame, "CAM_F0", size)
            if agent is not None:
                found = (frame, agent)
                break
        if found:
            break
    assert found is not None, "no unoccluded agent in front of the ego in the test logs"
    frame, (i, (u, v), corner_uv) = found
    image, ids = render_arrays(frame, m, "CAM_F0", size, with_ids=True)
    assert image.size == size and ids.shape == (size[1], size[0])
    assert ids[v, u] == i + 1, f"agent {i} centre at pixel {(u, v)} shows id {ids[v, u]}"
    pixel = np.asarray(image, dtype=np.float64)[v, u]
    base = np.array(palette.CLASS_COLOURS[str(frame["anns"]["gt_names"][i])], dtype=np.float64)
    cosine = pixel @ base / (np.linalg.norm(pixel) * np.linalg.norm(base))
    ratio = np.linalg.norm(pixel) / np.linalg.norm(base)
    assert cosine > 0.999 and palette.DEPTH_FLOOR * palette.AMBIENT * 0.9 < ratio <= 1.0 + 1e-9, (pixel, base)
    # the painted silhouette is the box NAVSIM projects: the bounding rectangles agree to a pixel
    vs, us = np.nonzero(ids == i + 1)
    lo, hi = corner_uv.min(axis=0), corner_uv.max(axis=0)
    assert abs(us.min() - np.floor(lo[0])) <= 1 and abs(us.max() - np.floor(hi[0])) <= 1
    assert abs(vs.min() - np.floor(lo[1])) <= 1 and abs(vs.max() - np.floor(hi[1])) <= 1


# --- (b) sky above the horizon, road below ---------------------------------------------------------------------

def test_sky_above_road_below_on_a_straight_road(world):
    m, logs = world
    blocks = {str(b.fid): b for b in m.roadblocks}
    centres = np.array([i.polygon.centroid.coords[0] for i in m.intersections]) + m.origin
    chosen = None
    for frames in logs:
        for frame in frames:
            ego = frame["ego2global_translation"]
            block = blocks.get(frame["roadblock_ids"][0]) if frame["roadblock_ids"] else None
            if block is None or np.hypot(*(centres - ego[:2]).T).min() < 70.0:
                continue
            ahead = ego_to_global(frame, np.array([[8.0, 0.0, 0.0]]))  # ground 8 m ahead of the rear axle
            if block.polygon.buffer(-1.0).contains(shapely.Point(ahead[0, :2] - m.origin)):
                chosen = (frame, ahead)
                break
        if chosen:
            break
    assert chosen is not None, "no frame on a straight roadblock away from junctions"
    frame, ahead = chosen
    frame = without_boxes(with_image_size([frame], SMALL)[0])
    image = np.asarray(render_frame(frame, m, "CAM_F0", SMALL)).astype(int)
    cy = scaled_intrinsic(SMALL)[1, 2]
    sky = image[: int(cy) - 3]  # above the horizon of the level camera
    assert (sky[..., 2] > sky[..., 0]).mean() > 0.97, "sky is not blue above the horizon"
    uv, front, _ = project_global(frame, "CAM_F0", ahead)
    u, v = uv[0]
    assert front[0] and v > cy
    road = image[int(v), int(u)]
    assert np.abs(road - np.array(palette.ASPHALT)).max() <= 12, f"pixel {(int(u), int(v))} is {road}, not asphalt"
    assert (image[int(cy) + 3:, :, 2] <= image[int(cy) + 3:, :, 0] + 40).mean() > 0.9, "ground is not below"


# --- (c) determinism --------------------------------------------------------------------------------------------

def test_same_inputs_give_identical_jpegs(world, tmp_path):
    m, logs = world
    frames = with_image_size(logs[0][:2], SMALL)
    a = write_log_images(frames, m, tmp_path / "a", size=SMALL)
    b = write_log_images(frames, m, tmp_path / "b", size=SMALL)
    assert len(a) == 2 * 3
    for pa, pb in zip(a, b):
        assert pa.read_bytes() == pb.read_bytes()
        assert pa.relative_to(tmp_path / "a") == pb.relative_to(tmp_path / "b")
    frame = frames[0]
    assert a[0] == tmp_path / "a" / frame["cams"]["CAM_F0"]["data_path"]
    with Image.open(a[0]) as im:
        assert im.format == "JPEG" and im.size == SMALL
    assert not list((tmp_path / "a").rglob("*.tmp"))
    # caches (per-map scene, per-camera background) change nothing: a cold start gives the same bytes
    background_cache.clear()
    scene_cache.clear()
    c = write_log_images(frames[:1], m, tmp_path / "c", cameras=("CAM_F0",), size=SMALL)
    assert c[0].read_bytes() == a[0].read_bytes()
    # frames still carrying the native intrinsic render the same image
    native = np.asarray(render_frame(logs[0][0], m, "CAM_L0", SMALL))
    assert np.array_equal(native, np.asarray(render_frame(frames[0], m, "CAM_L0", SMALL)))


# --- (d) near-plane clipping ------------------------------------------------------------------------------------

def test_object_behind_the_camera_draws_nothing(world):
    m, logs = world
    frame = logs[0][0]
    empty = np.asarray(render_frame(without_boxes(frame), m, "CAM_F0", SMALL))
    behind = without_boxes(frame, [[-6.0, 0.0, 1.0, 4.5, 1.9, 2.0, 0.3]], ["vehicle"])
    assert np.array_equal(np.asarray(render_frame(behind, m, "CAM_F0", SMALL)), empty)
    # a long box beside the camera, reaching from behind it to ahead of it: only its front part shows,
    # on the left of the image, nothing wraps around to the right
    cam_x = float(frame["lidar2ego_translation"][0] + frame["cams"]["CAM_F0"]["sensor2lidar_translation"][0])
    beside = without_boxes(frame, [[cam_x, 2.5, 0.8, 14.0, 1.8, 1.6, 0.0]], ["vehicle"])
    changed = np.any(np.asarray(render_frame(beside, m, "CAM_F0", SMALL)) != empty, axis=-1)
    cols = np.flatnonzero(changed.any(axis=0))
    assert len(cols) > 0 and cols.max() < scaled_intrinsic(SMALL)[0, 2]


def test_clip_polygon_keeps_what_is_in_front():
    square = np.array([[-1.0, 0.0, -2.0], [1.0, 0.0, -2.0], [1.0, 0.0, 2.0], [-1.0, 0.0, 2.0]])  # crosses z = 0
    near = np.array([[0.0, 0.0, 1.0, -NEAR]])
    clipped = clip_polygon(square, near)
    assert (clipped[:, 2] >= NEAR - 1e-12).all()
    area = shapely.Polygon(clipped[:, [0, 2]]).area
    assert area == pytest.approx(2.0 * (2.0 - NEAR))
    assert len(clip_polygon(square - [0, 0, 5.0], near)) == 0
    l_shape = np.array([[0, 0, -1], [3, 0, -1], [3, 0, 1], [1, 0, 1], [1, 0, 3], [0, 0, 3]], dtype=float)
    kept = clip_polygon(l_shape, near)  # a concave polygon keeps its exact area in front
    assert shapely.Polygon(kept[:, [0, 2]]).area == pytest.approx(3 * (1 - NEAR) + 1 * 2)


# --- traffic lights -------------------------------------------------------------------------------------------

def test_lamps_follow_the_logged_status(world):
    m, _ = world
    props = build_signals(m)
    heads_per_connector = np.unique(props.lamp_connector, return_counts=True)[1]
    assert (heads_per_connector == len(LAMPS)).all()  # one head of three lamps per lane connector
    assert set(props.lamp_connector.tolist()) == {c.fid for c in m.connectors}
    red_fid, green_fid = int(props.lamp_connector[0]), int(props.lamp_connector[3])
    colours = lamp_colours(props, [(red_fid, True), (green_fid, False)])
    lit = {tuple(v) for v in palette.LAMP_LIT.values()}
    for k, name in enumerate(LAMPS):
        assert tuple(colours[k]) == (palette.LAMP_LIT["red"] if name == "red" else palette.LAMP_DARK[name])
        assert tuple(colours[3 + k]) == (palette.LAMP_LIT["green"] if name == "green" else palette.LAMP_DARK[name])
    assert not any(tuple(c) in lit for c in colours[6:])  # connectors the frame does not list stay dark
    assert not any(tuple(c) == palette.LAMP_LIT["amber"] for c in colours)  # amber is never lit


# --- intrinsics ------------------------------------------------------------------------------------------------

def test_scaled_intrinsic_describes_the_smaller_image():
    k = scaled_intrinsic((480, 270))
    assert np.allclose(k, [[1545 / 4, 0, 240], [0, 1545 / 4, 140], [0, 0, 1]])
    assert np.array_equal(scaled_intrinsic(NATIVE_SIZE), INTRINSIC)
    assert np.allclose(image_intrinsic(INTRINSIC, (480, 270)), k)  # native log matrix: scaled
    assert np.allclose(image_intrinsic(k, (480, 270)), k)  # already scaled: used as is
    # a ray through a native pixel corner hits the same relative position in the small image
    p = np.array([3.0, -1.0, 20.0])
    uv_native = (INTRINSIC @ p)[:2] / p[2]
    uv_small = (k @ p)[:2] / p[2]
    assert np.allclose(uv_small, uv_native * [480 / 1920, 270 / 1080])
    with pytest.raises(ConfigError):
        scaled_intrinsic((0, 10))
