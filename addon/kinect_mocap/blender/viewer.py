"""What the viewport shows while capturing, after the thesis's viewer: the sensor image behind the
performer (depth, colour or none), the measured skeleton as an overlay, and each bone's axes.

The background is an image empty standing behind the performer, fed from the stream's preview
images (``set_preview``); the overlays are GPU draw handlers reading module state the capture
operator updates (``set_measured_joints``), so drawing never touches the stream.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..core import joints

IMAGE_NAME = "KinectMocap Preview"
EMPTY_NAME = "KinectMocap Background"
BACKGROUND_DISTANCE_M = 3.0   # behind the performer, along the camera's view (+Y)
BACKGROUND_SIZE_M = 4.0
AXIS_LENGTH_M = 0.08

_state = {"joints_m": None, "valid": None, "handlers": [], "shaders": {}}

# Lines of the measured skeleton: (joint, joint) pairs of the bone tree, pelvis bones skipped.
SKELETON_LINES: tuple[tuple[int, int], ...] = tuple(
    (b.head, b.tail) for b in joints.BONES if b.head >= 0 and b.tail >= 0)


def set_measured_joints(positions_m, valid) -> None:
    """Armature-space metres (15, 3) of the latest measured frame, and which joints were seen."""
    _state["joints_m"] = None if positions_m is None else np.asarray(positions_m, np.float32)
    _state["valid"] = None if valid is None else np.asarray(valid, bool)
    _redraw()


def _redraw() -> None:
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()


# --- background image ----------------------------------------------------------------------------

def _preview_image(width: int, height: int):
    image = bpy.data.images.get(IMAGE_NAME)
    if image is None or tuple(image.size) != (width, height):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(IMAGE_NAME, width, height, alpha=False, float_buffer=False)
    return image


def preview_to_rgba(kind: str, pixels) -> np.ndarray:
    """(H, W) depth in mm or (H, W, 3|4) uint8 colour -> (H, W, 4) float32 RGBA, Blender's bottom-up rows."""
    a = np.asarray(pixels)
    if kind == 'DEPTH':
        depth = a.astype(np.float32)
        seen = depth > 0
        near, far = 500.0, 4500.0  # the working range of a structured-light sensor, in mm
        grey = np.where(seen, 1.0 - np.clip((depth - near) / (far - near), 0.0, 1.0), 0.0)
        rgba = np.stack([grey, grey, grey, np.ones_like(grey)], axis=-1)
    else:
        rgb = a[..., :3].astype(np.float32) / 255.0
        rgba = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=-1)
    return np.ascontiguousarray(rgba[::-1], dtype=np.float32)


def set_preview(context, kind: str, pixels) -> None:
    """Show a preview image (see :func:`preview_to_rgba`) behind the performer when that kind is on."""
    settings = context.scene.kinect_mocap
    if settings.background != kind or pixels is None:
        return
    rgba = preview_to_rgba(kind, pixels)
    height, width = rgba.shape[:2]
    image = _preview_image(width, height)
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    _background_empty(context, image)


def _background_empty(context, image):
    obj = bpy.data.objects.get(EMPTY_NAME)
    if obj is None:
        obj = bpy.data.objects.new(EMPTY_NAME, None)
        obj.empty_display_type = 'IMAGE'
        obj.empty_image_depth = 'BACK'
        obj.empty_display_size = BACKGROUND_SIZE_M
        obj.location = (0.0, BACKGROUND_DISTANCE_M, BACKGROUND_SIZE_M * 0.375)
        obj.rotation_euler = (np.pi / 2, 0.0, 0.0)  # upright, facing the camera (-Y)
        obj.hide_render = True
        obj.hide_select = True
        context.scene.collection.objects.link(obj)
    obj.data = image
    obj.hide_viewport = False
    return obj


def _hide_background() -> None:
    obj = bpy.data.objects.get(EMPTY_NAME)
    if obj is not None:
        obj.hide_viewport = True


# --- overlays ------------------------------------------------------------------------------------

def _shader():
    if "line" not in _state["shaders"]:
        import gpu
        _state["shaders"]["line"] = gpu.shader.from_builtin('POLYLINE_SMOOTH_COLOR')
    return _state["shaders"]["line"]


def skeleton_segments(positions_m, valid) -> tuple[np.ndarray, np.ndarray]:
    """Line end points and colours for the measured skeleton; a bone is drawn when both ends were seen."""
    pts, cols = [], []
    for a, b in SKELETON_LINES:
        if valid[a] and valid[b]:
            pts += [positions_m[a], positions_m[b]]
            cols += [(0.1, 1.0, 0.3, 1.0)] * 2
    return np.asarray(pts, np.float32).reshape(-1, 3), np.asarray(cols, np.float32).reshape(-1, 4)


def axes_segments(arm_obj) -> tuple[np.ndarray, np.ndarray]:
    """Each pose bone's X/Y/Z axes (red/green/blue) at its head, in world space."""
    if arm_obj is None or arm_obj.type != 'ARMATURE':
        return np.zeros((0, 3), np.float32), np.zeros((0, 4), np.float32)
    world = np.array(arm_obj.matrix_world)
    pts, cols = [], []
    colours = ((1.0, 0.2, 0.2, 1.0), (0.2, 1.0, 0.2, 1.0), (0.3, 0.5, 1.0, 1.0))
    for pb in arm_obj.pose.bones:
        m = world @ np.array(pb.matrix)
        head = m[:3, 3]
        for axis in range(3):
            direction = m[:3, axis] / max(np.linalg.norm(m[:3, axis]), 1e-9)
            pts += [head, head + AXIS_LENGTH_M * direction]
            cols += [colours[axis]] * 2
    return np.asarray(pts, np.float32).reshape(-1, 3), np.asarray(cols, np.float32).reshape(-1, 4)


def draw_lines(points, colours, width: float, viewport_size) -> None:
    """Draw line segments (pairs of points, world space) into the bound framebuffer."""
    if len(points) == 0:
        return
    import gpu
    from gpu_extras.batch import batch_for_shader
    shader = _shader()
    batch = batch_for_shader(shader, 'LINES', {"pos": points.tolist(), "color": colours.tolist()})
    shader.uniform_float("viewportSize", tuple(viewport_size))
    shader.uniform_float("lineWidth", width)
    gpu.state.depth_test_set('NONE')
    batch.draw(shader)


def _draw_callback() -> None:
    scene = bpy.context.scene
    settings = getattr(scene, "kinect_mocap", None)
    region = bpy.context.region
    if settings is None or region is None:
        return
    size = (region.width, region.height)
    if settings.show_skeleton and _state["joints_m"] is not None:
        arm = settings.armature
        pts, cols = skeleton_segments(_state["joints_m"], _state["valid"])
        if arm is not None and len(pts):
            world = np.array(arm.matrix_world, np.float32)
            pts = pts @ world[:3, :3].T + world[:3, 3]
        draw_lines(pts, cols, 3.0, size)
    if settings.show_axes:
        draw_lines(*axes_segments(settings.armature), 2.0, size)


def sync(context) -> None:
    """Bring the viewport in line with the settings (called when a viewer option changes)."""
    settings = context.scene.kinect_mocap
    if settings.background == 'NONE':
        _hide_background()
    elif bpy.data.images.get(IMAGE_NAME) is not None:
        _background_empty(context, bpy.data.images[IMAGE_NAME])
    _redraw()


def register() -> None:
    if not _state["handlers"]:
        handler = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), 'WINDOW', 'POST_VIEW')
        _state["handlers"].append(handler)


def unregister() -> None:
    for handler in _state["handlers"]:
        bpy.types.SpaceView3D.draw_handler_remove(handler, 'WINDOW')
    _state["handlers"].clear()
    _state["shaders"].clear()
    _state["joints_m"] = None
