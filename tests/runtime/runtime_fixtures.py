"""Generated hands for the runtime tests (no fixtures are downloaded)."""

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
