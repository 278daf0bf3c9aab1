"""Analytic test scenes: a table plane and boxes, ray-cast into an exact depth map, plus a pointing hand."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from membank.camera import Intrinsics
from membank.hand import FINGERS, NUM_JOINTS, WRIST
from pipeline.observation import Observation

INTRINSICS = Intrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)


@dataclass
class Scene:
    """A plane through ``point`` with ``normal``, and axis-aligned boxes ``(lo (3,), hi (3,))``, camera frame metres."""

    point: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.25, 0.8]))
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, -0.6]))
    boxes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Ray parameter of the first hit (inf when none) for rays ``(N, 3)`` origins and directions."""
        n = self.normal / np.linalg.norm(self.normal)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_plane = ((self.point - origins) @ n) / (dirs @ n)
        t = np.where(t_plane > 1e-9, t_plane, np.inf)
        for lo, hi in self.boxes:
            with np.errstate(divide="ignore", invalid="ignore"):
                a = (lo - origins) / dirs
                b = (hi - origins) / dirs
            t0 = np.nanmax(np.minimum(a, b), axis=1)
            t1 = np.nanmin(np.maximum(a, b), axis=1)
            hit = (t1 >= np.maximum(t0, 0)) & (t0 > 1e-9)
            t = np.where(hit, np.minimum(t, t0), t)
        return t


def render_depth(scene: Scene, spheres: np.ndarray | None = None, radius: float = 0.008,
                 intrinsics: Intrinsics = INTRINSICS) -> np.ndarray:
    """``(H, W)`` float32 depth in metres of ``scene`` plus optional occluding spheres ``(M, 3)``."""
    uv = intrinsics.pixel_grid().reshape(-1, 2)
    dirs = intrinsics.deproject(uv, 1.0)
    t = scene.cast(np.zeros_like(dirs), dirs)
    if spheres is not None:
        for c in spheres:
            b = dirs @ c
            dd = np.einsum("ij,ij->i", dirs, dirs)
            disc = b * b - dd * (c @ c - radius * radius)
            ts = np.where(disc >= 0, (b - np.sqrt(np.maximum(disc, 0))) / dd, np.inf)
            t = np.minimum(t, np.where(ts > 0, ts, np.inf))
    depth = np.where(np.isfinite(t), t * dirs[:, 2], 0.0)
    return depth.reshape(intrinsics.height, intrinsics.width).astype(np.float32)


def true_hit(scene: Scene, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Exact point where the ray ``origin + t·direction`` first meets the scene."""
    t = scene.cast(origin[None], direction[None])[0]
    return origin + t * direction


def pointing_hand(wrist: np.ndarray, direction: np.ndarray, up: np.ndarray = np.array([0.0, -1.0, 0.0])) -> np.ndarray:
    """``(21, 3)`` keypoints of a pointing right hand: index straight along ``direction``, others curled."""
    d = direction / np.linalg.norm(direction)
    side = np.cross(d, up)
    side /= np.linalg.norm(side)
    palm_n = np.cross(side, d)
    kp = np.zeros((NUM_JOINTS, 3))
    kp[WRIST] = wrist
    lengths = {"thumb": (0.035, 0.035, 0.03, 0.025), "index": (0.09, 0.045, 0.025, 0.02)}
    offsets = {"thumb": 0.03, "index": 0.0, "middle": -0.02, "ring": -0.038, "pinky": -0.055}
    for name, chain in FINGERS.items():
        if name == "index":
            pos = wrist.copy()
            for j, seg in zip(chain, lengths["index"], strict=True):
                pos = pos + seg * d
                kp[j] = pos
            continue
        base = wrist + 0.085 * d + offsets[name] * side
        if name == "thumb":
            base = wrist + 0.03 * d + 0.03 * side
        kp[chain[0]] = base
        # Curled: each next joint folds back under the palm.
        kp[chain[1]] = base + 0.03 * d - 0.02 * palm_n
        kp[chain[2]] = base + 0.01 * d - 0.04 * palm_n
        kp[chain[3]] = base - 0.01 * d - 0.035 * palm_n
    return kp


def observation(scene: Scene, spheres: np.ndarray | None = None) -> Observation:
    depth = render_depth(scene, spheres)
    color = np.full((*depth.shape, 3), 128, np.uint8)
    return Observation(color=color, depth=depth, intrinsics=INTRINSICS)


def finger_spheres(keypoints: np.ndarray, chain: tuple[int, ...], step: float = 0.004) -> np.ndarray:
    """Sphere centres sampled along the bones of ``chain`` (for occluding the scene with the finger)."""
    pts = [keypoints[a] + s * (keypoints[b] - keypoints[a])
           for a, b in zip(chain[:-1], chain[1:], strict=True)
           for s in np.linspace(0, 1, max(2, int(np.linalg.norm(keypoints[b] - keypoints[a]) / step)))]
    return np.array(pts)
