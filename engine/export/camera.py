"""Blender camera -> kernel `Camera`, as Cycles builds it (intern/cycles/blender/camera.cpp).

Viewplane (`blender_camera_viewplane`): the fitted axis (AUTO: the larger of W*aspect_x and
H*aspect_y, sized by sensor_width; HORIZONTAL/VERTICAL: sensor_width/sensor_height) spans
+-aspect, the other +-1; shift moves it by 2*aspect*shift; perspective scales it by
tan(fov/2) / aspect = 0.5*sensor/lens/aspect to depth 1, orthographic spans ortho_scale on the
fitted axis. The camera matrix has its scale removed (`transform_clear_scale`). DOF: aperture
radius lens*1e-3/(2*fstop) (orthographic: 1/(2*fstop)), focus at the focus object's depth
along the view axis or at `focus_distance`. Render border -> crop as Blender's render pipeline
(`RE_InitState`): disprect = (int)(border * size) in float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...kernel import Camera, SceneError
from .report import ExportWarnings


@dataclass(frozen=True)
class LensParams:
    """The camera data Cycles reads, with Cycles' defaults for a non-camera object."""

    projection: str = "PERSP"
    lens: float = 50.0
    sensor_width: float = 36.0
    sensor_height: float = 24.0
    sensor_fit: str = "AUTO"
    ortho_scale: float = 1.0
    shift_x: float = 0.0
    shift_y: float = 0.0
    clip_start: float = 1e-5
    clip_end: float = 1e5

    @staticmethod
    def from_camera(cam) -> LensParams:
        return LensParams(
            cam.type,
            cam.lens,
            cam.sensor_width,
            cam.sensor_height,
            cam.sensor_fit,
            cam.ortho_scale,
            cam.shift_x,
            cam.shift_y,
            cam.clip_start,
            cam.clip_end,
        )


def screen_window(
    p: LensParams, width: int, height: int, pixel_aspect: tuple[float, float]
) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the full frame at depth 1 (persp) or in camera units."""
    x_ratio = width * pixel_aspect[0]
    y_ratio = height * pixel_aspect[1]
    if p.sensor_fit == "AUTO":
        horizontal, sensor = x_ratio > y_ratio, p.sensor_width
    elif p.sensor_fit == "HORIZONTAL":
        horizontal, sensor = True, p.sensor_width
    else:
        horizontal, sensor = False, p.sensor_height
    if horizontal:
        aspect = x_ratio / y_ratio
        x_half, y_half = aspect, 1.0
    else:
        aspect = y_ratio / x_ratio
        x_half, y_half = 1.0, aspect
    if p.projection == "ORTHO":
        x_half *= p.ortho_scale / (aspect * 2.0)
        y_half *= p.ortho_scale / (aspect * 2.0)
        aspect = p.ortho_scale / 2.0
    dx = 2.0 * aspect * p.shift_x
    dy = 2.0 * aspect * p.shift_y
    window = np.array([-x_half + dx, x_half + dx, -y_half + dy, y_half + dy])
    if p.projection != "ORTHO":
        window *= 0.5 * sensor / p.lens / aspect  # tan(fov / 2) / aspect
    return tuple(float(x) for x in window)


def border_crop(
    border: tuple[float, float, float, float], width: int, height: int
) -> tuple[int, int, int, int]:
    """Blender's render border (min_x, max_x, min_y, max_y; 0..1, y up) -> kernel crop
    (x0, y0 from the top, w, h) in full-frame pixels."""
    f32 = np.float32
    min_x, max_x, min_y, max_y = (f32(b) for b in border)
    x0, x1 = int(min_x * f32(width)), int(max_x * f32(width))
    y0, y1 = int(min_y * f32(height)), int(max_y * f32(height))
    if x1 - x0 < 1 or y1 - y0 < 1:
        raise SceneError(
            f"render border {tuple(float(b) for b in border)} covers no pixel of the "
            f"{width}x{height} frame"
        )
    return x0, height - y1, x1 - x0, y1 - y0


def clear_scale(matrix: np.ndarray) -> np.ndarray:
    """Cycles' transform_clear_scale: unit-length axes, translation kept."""
    m = np.array(matrix, np.float64)
    for i in range(3):
        length = np.linalg.norm(m[:3, i])
        if length > 0:
            m[:3, i] /= length
    return m


def render_resolution(render) -> tuple[int, int]:
    """Full-frame pixels: resolution x percentage / 100 in integers, as Blender computes it."""
    pct = render.resolution_percentage
    return render.resolution_x * pct // 100, render.resolution_y * pct // 100


def export_camera(
    depsgraph,
    camera_object,
    resolution: tuple[int, int] | None,
    border,
    engine,
    warnings: ExportWarnings,
) -> Camera:
    scene = depsgraph.scene_eval
    render = scene.render
    width, height = resolution if resolution is not None else render_resolution(render)
    if border is None and render.use_border:
        border = (
            render.border_min_x,
            render.border_max_x,
            render.border_min_y,
            render.border_max_y,
        )
    crop = None if border is None else border_crop(border, width, height)
    if crop == (0, 0, width, height):
        crop = None

    cam_eval = camera_object.evaluated_get(depsgraph)
    if engine is not None:
        matrix = np.array(engine.camera_model_matrix(cam_eval, use_spherical_stereo=False))
    else:
        matrix = np.array(cam_eval.matrix_world)
    world_from_camera = clear_scale(matrix)

    if cam_eval.type == "CAMERA":
        data = cam_eval.data
        params = LensParams.from_camera(data)
    else:
        data = None
        params = LensParams()
        warnings.add(
            f"Camera object '{camera_object.name}' is a {cam_eval.type.lower()}, not a camera: "
            "rendered with a default 50 mm lens, as Cycles does"
        )
    if params.projection == "PANO":
        warnings.add(
            f"Camera '{camera_object.name}': panoramic projection not modelled (perspective used)"
        )
        params = LensParams(**{**params.__dict__, "projection": "PERSP"})
    pixel_aspect = (render.pixel_aspect_x, render.pixel_aspect_y)
    window = screen_window(params, width, height, pixel_aspect)
    aperture, focus = _depth_of_field(data, params, world_from_camera, depsgraph, warnings)
    return Camera(
        world_from_camera=world_from_camera,
        width=int(width),
        height=int(height),
        projection="orthographic" if params.projection == "ORTHO" else "perspective",
        screen_window=window,
        clip_start=float(params.clip_start),
        clip_end=float(params.clip_end),
        aperture_radius=aperture,
        focus_distance=focus,
        crop=crop,
    )


def _depth_of_field(data, params: LensParams, world_from_camera, depsgraph, warnings):
    """(aperture_radius, focus_distance) as Cycles' blender_camera_from_object computes them."""
    if data is None or not data.dof.use_dof:
        return 0.0, 1.0
    dof = data.dof
    fstop = max(dof.aperture_fstop, 1e-5)
    if params.projection == "ORTHO":
        aperture = 1.0 / (2.0 * fstop)
    else:
        aperture = params.lens * 1e-3 / (2.0 * fstop)
    if dof.focus_object is not None:
        target = dof.focus_object.evaluated_get(depsgraph)
        target_matrix = np.array(target.matrix_world)
        bone_name = getattr(dof, "focus_subtarget", "")
        if bone_name and target.pose is not None and bone_name in target.pose.bones:
            target_matrix = target_matrix @ np.array(target.pose.bones[bone_name].matrix)
        view_dir = -world_from_camera[:3, 2]
        focus = abs(float(view_dir @ (target_matrix[:3, 3] - world_from_camera[:3, 3])))
    else:
        focus = dof.focus_distance
    if dof.aperture_blades >= 3 or abs(dof.aperture_ratio - 1.0) > 1e-6:
        warnings.add(f"Camera '{data.name}': bokeh blades and ratio not modelled (round aperture)")
    return float(aperture), float(max(focus, 1e-5))


def camera_from_view(
    view_matrix: np.ndarray, window_matrix: np.ndarray, width: int, height: int
) -> Camera:
    """The kernel Camera of a 3D viewport region: RegionView3D's view_matrix (world -> view)
    and window_matrix (view -> clip, OpenGL conventions, as Blender's perspective_m4 and
    orthographic_m4 build them) for a region of width x height pixels. Works for every view
    (perspective, orthographic, camera view with its zoom and offset) because it reads the
    frustum the region draws, not the camera's settings; depth of field is not modelled.

    Perspective: a point at depth 1 (z = -1) lands at x_ndc = w00 x - w02, so the screen window
    is ((-1 + w02) / w00, (1 + w02) / w00) and likewise in y; near and far come from w22, w23.
    Orthographic: x_ndc = w00 x + w03. Blender's orthographic views clip from a negative
    depth (in front of and behind the eye); the kernel clips from depth 0, so the origin moves
    back to the near plane."""
    w = np.asarray(window_matrix, np.float64)
    world_from_camera = clear_scale(np.linalg.inv(np.asarray(view_matrix, np.float64)))
    orthographic = abs(w[3, 3] - 1.0) < 1e-9 and abs(w[3, 2]) < 1e-9
    if orthographic:
        window = (
            (-1.0 - w[0, 3]) / w[0, 0],
            (1.0 - w[0, 3]) / w[0, 0],
            (-1.0 - w[1, 3]) / w[1, 1],
            (1.0 - w[1, 3]) / w[1, 1],
        )
        depth_range = -2.0 / w[2, 2]
        near = depth_range * (-w[2, 3] - 1.0) / 2.0
        far = near + depth_range
        if near < 0:
            world_from_camera = world_from_camera @ _translation(0.0, 0.0, -near)
            near, far = 0.0, far - near
    else:
        window = (
            (-1.0 + w[0, 2]) / w[0, 0],
            (1.0 + w[0, 2]) / w[0, 0],
            (-1.0 + w[1, 2]) / w[1, 1],
            (1.0 + w[1, 2]) / w[1, 1],
        )
        near = w[2, 3] / (w[2, 2] - 1.0)
        far = w[2, 3] / (w[2, 2] + 1.0)
    return Camera(
        world_from_camera=world_from_camera,
        width=int(width),
        height=int(height),
        projection="orthographic" if orthographic else "perspective",
        screen_window=tuple(float(x) for x in window),
        clip_start=float(near),
        clip_end=float(far),
    )


def _translation(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m
