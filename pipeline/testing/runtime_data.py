"""Generated hands, object crops, simulated views and small banks for the runtime tests and benchmarks."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from membank.hand import FINGERS, INDEX_MCP, INDEX_TIP, NUM_JOINTS, THUMB_MCP, WRIST


def random_hands(n: int, seed: int = 0) -> np.ndarray:
    """``(n, 21, 3)`` plausible-looking random hands (palm + bent finger chains), metres, camera frame."""
    rng = np.random.default_rng(seed)
    kp = np.zeros((n, NUM_JOINTS, 3))
    bases = np.array([[0.03, -0.03, 0], [0.09, -0.02, 0], [0.09, 0.0, 0], [0.085, 0.02, 0], [0.075, 0.035, 0]])
    for f, (name, chain) in enumerate(FINGERS.items()):
        pos = bases[f] + rng.normal(0, 0.004, size=(n, 3))
        direction = np.array([1.0, 0.3 if name == "thumb" else 0.05 * (f - 2), 0.0])
        bend = rng.uniform(0, 1.4, size=n)
        for j, joint in enumerate(chain):
            kp[:, joint] = pos
            ang = bend * (j + 1) / 3
            step = np.stack([np.cos(ang) * direction[0], np.full(n, direction[1]), -np.sin(ang)], axis=1)
            pos = pos + 0.025 * step + rng.normal(0, 0.002, size=(n, 3))
    kp[:, WRIST] = rng.normal(0, 0.003, size=(n, 3))
    R = Rotation.random(n, random_state=seed).as_matrix()
    return np.einsum("nij,nkj->nki", R, kp) + np.array([0, 0, 0.5])


def pinch(closing=(1.0, 0.0, 0.0), approach=(0.0, 0.0, 1.0), centre=(0.0, 0.0, 0.45)) -> np.ndarray:
    """A pinch gesture: thumb MCP → index MCP along ``closing``, the index finger reaching along ``approach``."""
    c, a, o = (np.asarray(v, dtype=np.float64) for v in (closing, approach, centre))
    kp = np.zeros((NUM_JOINTS, 3))
    side = np.cross(a, c)
    for name, chain in FINGERS.items():
        offset = {"thumb": -0.5, "index": 0.5, "middle": 0.7, "ring": 0.9, "pinky": 1.1}[name]
        for j, joint in enumerate(chain):
            kp[joint] = o + 0.05 * offset * c + 0.02 * j * a + 0.01 * side * (name not in ("thumb", "index"))
    kp[THUMB_MCP] = o - 0.025 * c
    kp[INDEX_MCP] = o + 0.025 * c
    kp[INDEX_TIP] = o + 0.025 * c + 0.07 * a
    kp[WRIST] = o - 0.06 * a + 0.01 * side
    return kp


def synthetic_object(seed: int, size: int = 160) -> tuple[np.ndarray, np.ndarray]:
    """An object crop: textured body + handle on a noisy background; ``(H, W, 3)`` uint8 and ``(H, W)`` bool."""
    import cv2

    rng = np.random.default_rng(seed)
    mask = np.zeros((size, size), np.uint8)
    c = size / 2 + rng.uniform(-8, 8, 2)
    axes = (int(size * rng.uniform(0.18, 0.3)), int(size * rng.uniform(0.12, 0.22)))
    ang = rng.uniform(0, 180)
    cv2.ellipse(mask, (int(c[0]), int(c[1])), axes, ang, 0, 360, 1, -1)
    # a handle: a thick arc or a bar sticking out on one side
    t = np.deg2rad(ang)
    d = np.array([np.cos(t), np.sin(t)])
    end = c + d * axes[0] * rng.uniform(1.3, 1.7)
    cv2.line(mask, (int(c[0]), int(c[1])), (int(end[0]), int(end[1])), 1, int(size * 0.05))
    img = np.empty((size, size, 3), np.uint8)
    img[:] = rng.integers(60, 200, 3)
    img = np.clip(img + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8)
    body = np.array(rng.integers(0, 255, 3), np.uint8)
    stripe = np.array(rng.integers(0, 255, 3), np.uint8)
    vv, uu = np.mgrid[0:size, 0:size]
    stripes = ((uu * np.cos(t + 1) + vv * np.sin(t + 1)) // 9).astype(int) % 2 == 0
    obj = np.where(stripes[..., None], body, stripe)
    img[mask > 0] = obj[mask > 0]
    return img, mask > 0


def similarity_pair(seed: int, size: int = 160):
    """Source and a target that is the source under a random similarity transform, plus the (2, 3) map."""
    import cv2

    rng = np.random.default_rng(seed + 1000)
    img, mask = synthetic_object(seed, size)
    angle = rng.uniform(-180, 180)
    scale = rng.uniform(0.7, 1.3)
    out = int(size * 1.2)
    A = cv2.getRotationMatrix2D((size / 2, size / 2), angle, scale)
    A[:, 2] += (out - size) / 2 + rng.uniform(-10, 10, 2)
    # warpAffine samples dst(x) = src(A⁻¹ x) with pixel centres at integers: the same map for points.
    t_img = cv2.warpAffine(img, A, (out, out), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    t_mask = cv2.warpAffine(mask.astype(np.uint8), A, (out, out), flags=cv2.INTER_NEAREST) > 0
    bg = np.clip(rng.integers(40, 220, 3) + rng.normal(0, 10, (out, out, 3)), 0, 255).astype(np.uint8)
    t_img = np.where(t_mask[..., None], t_img, bg)
    return (img, mask), (t_img, t_mask), A


def inside_points(mask: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``(n, 2)`` random (u, v) pixels inside a mask, at least 2 px from its border."""
    import cv2

    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    v, u = np.nonzero(inner)
    pick = np.random.default_rng(seed).choice(len(u), n, replace=False)
    return np.stack([u[pick], v[pick]], axis=1).astype(np.float64)


def sim_view(category: str, seed: int, yaw: float, size: int = 256, pitch_deg: float = 35.0):
    """A part-labelled object crop rendered by the synthetic world (pipeline.sim).

    Returns ``rgb (H, W, 3)``, ``depth (H, W)`` metres, ``object mask``, ``{part: mask}``; the object is
    turned by ``yaw`` (radians) about its vertical axis and seen from ``pitch_deg`` above the table.
    """
    import pybullet as p

    from membank.camera import Intrinsics
    from pipeline.sim.objects import build_object
    from pipeline.sim.render import Camera, render

    client = p.connect(p.DIRECT)
    try:
        model = build_object(category, rng=np.random.default_rng(seed))
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
        obj = model.spawn(client, T, fixed=True)
        plane = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1, 1, 0.01], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[1, 1, 0.01], rgbaColor=[0.55, 0.5, 0.45, 1],
                                  physicsClientId=client)
        p.createMultiBody(0, plane, vis, [0, 0, -0.01], physicsClientId=client)
        dims = model.dimensions
        centre = np.array([0.0, 0.0, dims[2] / 2])
        dist = 1.5 * float(np.linalg.norm(dims))
        pitch = np.deg2rad(pitch_deg)
        eye = centre + dist * np.array([0.0, -np.cos(pitch), np.sin(pitch)])
        K = Intrinsics(size * 1.1, size * 1.1, size / 2 - 0.5, size / 2 - 0.5, size, size)
        frame = render(client, Camera.look_at(K, eye, centre))
        parts = {name.split("/", 1)[1]: m for name, m in obj.part_masks(frame.body, frame.link).items()}
        return frame.rgb, frame.depth, obj.mask(frame.body), parts
    finally:
        p.disconnect(client)


# (category, part, grasp type, hand) of the generated memory entries, after the synthetic task table.
BANK_ENTRIES = (
    ("mug", "handle", "hook", "right"),
    ("mug", "body", "power", "left"),
    ("bottle", "cap", "pinch_tip", "right"),
    ("hammer", "handle", "power", "right"),
)


def triplet_rows(per_entry: int = 3, size: int = 128, seed: int = 0) -> list[dict]:
    """Bank rows (membank.schema columns) from the synthetic world: object crops, masks, part contact points,
    and the grasp gesture of the part's grasp type (parametric hand, random wrist pose, camera frame)."""
    from membank import schema
    from membank.hand import canonicalize
    from pipeline.sim.hand_model import HandModel

    rng = np.random.default_rng(seed)
    rows = []
    for e, (category, part, grasp_type, side) in enumerate(BANK_ENTRIES):
        for j in range(per_entry):
            rgb, _, mask, parts = sim_view(category, 1000 * e + j, rng.uniform(-1.3, -0.2), size=size, pitch_deg=50)
            v, u = np.nonzero(parts[part])
            near = np.argsort((u - np.median(u)) ** 2 + (v - np.median(v)) ** 2)[:5]
            wrist = np.eye(4)
            wrist[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            wrist[:3, 3] = [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 0.7)]
            kp3 = HandModel(size=float(rng.uniform(0.9, 1.1))).keypoints(grasp_type, wrist, side)
            kp2 = kp3[:, :2] / kp3[:, 2:] * 600 + 320
            clip = f"synthetic/{category}/{part}/{j}"
            rows.append({
                "triplet_id": schema.triplet_id("synthetic", clip, 10, side), "source": "synthetic", "clip": clip,
                "category": category, "category_id": "", "task": f"{category}.{part}", "task_id": "",
                "event": "Grasp", "hand_side": side, "contact_frame": 10, "source_frame": 5,
                "keypoints_2d": kp2.astype(np.float32), "keypoints_3d": kp3.astype(np.float32),
                "gesture": canonicalize(kp3.astype(np.float32), side), "image": schema.encode_png(rgb),
                "image_width": size, "image_height": size, "crop_box": np.array([0, 0, size, size], np.int32),
                "contact_points": np.stack([u[near], v[near]], axis=1).astype(np.float32),
                "object_mask": schema.encode_png(mask.astype(np.uint8) * 255),
                "intrinsics": np.array([600.0, 0, 320, 0, 600, 240, 0, 0, 1]), "frame_width": 640,
                "frame_height": 480, "part": part,
            })
    return rows


def build_bank(root, per_entry: int = 3):
    """A membank Bank (membank.bank API) holding :func:`triplet_rows`."""
    from membank import schema
    from membank.bank import Bank

    bank = Bank.create(root)
    bank.append(schema.rows_to_table(triplet_rows(per_entry)), run_id="fixture")
    return bank
