"""Pinhole cameras in PyBullet: RGB, metric depth and (body, link) segmentation, OpenCV conventions.

The camera is given as membank's :class:`~membank.camera.Intrinsics` plus ``T_world_cam`` (4, 4), the pose
of the OpenCV camera frame (x right, y down, z forward) in the PyBullet world frame. PyBullet's OpenGL
view/projection matrices, its z-buffer and its packed segmentation ids are converted here and nowhere
else, so everything that comes out is in the project's conventions::

    camera = Camera.look_at(kinect2_intrinsics(640, 360), eye=(0, -0.5, 0.5), target=(0, 0, 0.05))
    frame = render(client_id, camera)       # RenderedFrame
    frame.rgb      (H, W, 3) uint8 RGB
    frame.depth    (H, W) float32 metres along the optical axis (z, not ray length); 0 = nothing there
    frame.body     (H, W) int32 PyBullet body id per pixel, -1 = background
    frame.link     (H, W) int32 link index per pixel, -1 = base link (or background)
    camera.project(points_world)  # (N, 2) pixels

Rendering uses ``ER_TINY_RENDERER`` (pure CPU, no GL libraries). Its rasteriser puts pixel centres half a
pixel off OpenCV's; the projection matrix here compensates, so a point projected with
``Intrinsics.project`` lands on the pixel the renderer draws it at (checked by tests to < 0.5 px).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from membank.camera import Intrinsics

# Open3D's Kinect2ColorCameraDefault, which HOI4D's own 4D-seg scripts use for its 1920×1080 frames.
KINECT2_1080P = Intrinsics(fx=1059.9718, fy=1059.9718, cx=975.7193, cy=545.9533, width=1920, height=1080)

# OpenCV camera frame → OpenGL camera frame (y up, z backwards).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def kinect2_intrinsics(width: int = 1920, height: int = 1080) -> Intrinsics:
    """The Kinect2 colour intrinsics HOI4D tooling uses, resampled to ``width`` × ``height``."""
    return KINECT2_1080P.resize(width, height) if (width, height) != KINECT2_1080P.size else KINECT2_1080P


@dataclass(frozen=True)
class Camera:
    """A pinhole camera in the PyBullet world.

    Attributes:
        intrinsics: image size and K.
        T_world_cam: ``(4, 4)`` OpenCV camera frame → world.
        near, far: clipping planes, metres (depth beyond ``far`` reads as nothing).
    """

    intrinsics: Intrinsics
    T_world_cam: np.ndarray
    near: float = 0.02
    far: float = 5.0

    @classmethod
    def look_at(
        cls,
        intrinsics: Intrinsics,
        eye: np.ndarray,
        target: np.ndarray,
        up: np.ndarray = (0.0, 0.0, 1.0),
        near: float = 0.02,
        far: float = 5.0,
    ) -> Camera:
        """A camera at ``eye`` looking at ``target`` (world, metres) with image-up along ``up``."""
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: the view direction is parallel to 'up'")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], axis=1)
        T[:3, 3] = eye
        return cls(intrinsics, T, near, far)

    @property
    def T_cam_world(self) -> np.ndarray:
        """``(4, 4)`` world → OpenCV camera frame."""
        return np.linalg.inv(self.T_world_cam)

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world points → OpenCV camera frame."""
        T = self.T_cam_world
        return np.asarray(points_world, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    def to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """``(..., 3)`` camera-frame points → world."""
        T = self.T_world_cam
        return np.asarray(points_cam, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world points → ``(..., 2)`` pixels (u, v)."""
        return self.intrinsics.project(self.to_camera(points_world))

    def view_matrix(self) -> list[float]:
        """PyBullet's view matrix (OpenGL, column-major, 16 floats)."""
        return (_CV_TO_GL @ self.T_cam_world).T.ravel().tolist()

    def projection_matrix(self) -> list[float]:
        """PyBullet's projection matrix from the intrinsics (OpenGL, column-major, 16 floats)."""
        k, n, f = self.intrinsics, self.near, self.far
        w, h = k.width, k.height
        # The tiny renderer samples pixel (col, row) at NDC x = 2·col/W − 1, y = 1 − 2·(row + 1)/H, i.e.
        # half a pixel right of and below OpenCV's pixel centres; the cx, cy terms undo that.
        P = np.array(
            [
                [2 * k.fx / w, 0.0, 1.0 - 2 * k.cx / w, 0.0],
                [0.0, 2 * k.fy / h, (2 * k.cy + 2) / h - 1.0, 0.0],
                [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )
        return P.T.ravel().tolist()


@dataclass
class RenderedFrame:
    """One rendered view; arrays ``(H, W)`` unless said otherwise (see the module docstring)."""

    rgb: np.ndarray
    depth: np.ndarray
    body: np.ndarray
    link: np.ndarray

    def mask(self, body_id: int, link_index: int | None = None) -> np.ndarray:
        """``(H, W)`` bool pixels of a body (and one of its links: -1 = base)."""
        m = self.body == body_id
        return m if link_index is None else m & (self.link == link_index)


def render(
    client: int,
    camera: Camera,
    light_direction: tuple[float, float, float] = (0.4, -0.6, 1.0),
    shadow: bool = False,
) -> RenderedFrame:
    """Render the scene of PyBullet client ``client`` through ``camera``."""
    k = camera.intrinsics
    _, _, rgba, zbuf, seg = p.getCameraImage(
        k.width,
        k.height,
        viewMatrix=camera.view_matrix(),
        projectionMatrix=camera.projection_matrix(),
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        lightDirection=list(light_direction),
        lightAmbientCoeff=0.55,
        lightDiffuseCoeff=0.5,
        lightSpecularCoeff=0.05,
        shadow=int(shadow),
        physicsClientId=client,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[..., :3].copy()
    seg = np.asarray(seg, dtype=np.int64).reshape(k.height, k.width)
    background = seg < 0
    # Packed as body + ((link + 1) << 24); the background is −1.
    body = np.where(background, -1, seg & ((1 << 24) - 1)).astype(np.int32)
    link = np.where(background, -1, (seg >> 24) - 1).astype(np.int32)
    z = np.asarray(zbuf, dtype=np.float64).reshape(k.height, k.width)
    n, f = camera.near, camera.far
    depth = f * n / (f - (f - n) * z)
    depth = np.where(background | (z >= 1.0), 0.0, depth).astype(np.float32)
    return RenderedFrame(rgb=rgb, depth=depth, body=body, link=link)


def composite(front: RenderedFrame, back: RenderedFrame) -> RenderedFrame:
    """Z-merge two renders through the same camera, as if their scenes had been rendered together.

    Exact for the tiny renderer without shadows (each pixel shows its nearest surface), so a static
    backdrop rendered once can be merged under every frame of the moving bodies, which is cheaper
    than drawing the backdrop's many pixels again.
    """
    take = (front.depth > 0) & ((back.depth <= 0) | (front.depth <= back.depth))
    return RenderedFrame(
        rgb=np.where(take[..., None], front.rgb, back.rgb),
        depth=np.where(take, front.depth, back.depth),
        body=np.where(take, front.body, back.body),
        link=np.where(take, front.link, back.link),
    )
