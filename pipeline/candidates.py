"""Weight-free grasp candidates from an RGB-D observation (a stand-in for HGGD / AnyGrasp), and the slot
for those models' graspnetAPI output.

GraspNet/GPD-style geometric sampling on the single-view cloud (ten Pas et al., IJRR 2017; Fang et al., CVPR 2020):

1. back-project the depth (camera frame), crop to the workspace, voxel-downsample;
2. find the table plane (RANSAC): its points are neither seeds nor obstacles — the hand is checked against
   the plane itself (every finger and palm corner above it by ``table_clearance``);
3. seeds on the object (optionally inside a mask, optionally weighted by a Gaussian attention around C^T);
4. normals by kNN PCA, oriented toward the camera, of the points the checks read them from: the seeds and
   their neighbours within the hand's reach;
5. approaches: top-down (against the table normal), tilted cones around it, and against the seed normal;
   in-plane closing angles over [0, π); a few depths;
6. per frame, in grasp coordinates (x approach, y closing, z height): the slab swept by the fingers must
   hold ≥ ``min_points`` points of one cluster (split at gaps a finger fits into); the grasp is
   re-centred on that cluster and its width = cluster extent + 2·margin ≤ the gripper's; both finger
   columns and the palm column (everything the hand passes through on its way in along the approach)
   must be empty, and the camera must not see the fingertips as behind the observed surface;
7. score = weighted antipodal alignment, point support, finger coverage, approach verticality,
   width margin (and the attention weight); greedy NMS (3 cm, 30°); with ``T_base_cam``, only grasps
   whose pose, pre-grasp and lift the SR3 reaches (closed-form IK); the best ``max_candidates``.

Grasps come back in the camera frame, GraspNet convention (pipeline.grasp), sorted by score.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from membank.camera import depth_to_points
from pipeline.grasp import GRASPNET_TO_TOOL, Grasp, gaussian_attention, grasps_from_array, orientation_distance
from pipeline.observation import Observation
from pipeline.robot.execute import ExecuteConfig
from pipeline.robot.gripper_geometry import WHEELTEC_120, GripperGeometry


@dataclass
class CandidateConfig:
    """Knobs of :func:`generate_candidates`. Metres, degrees."""

    gripper: GripperGeometry = WHEELTEC_120
    voxel_size: float = 0.004
    min_range: float = 0.1
    max_range: float = 2.0
    # Base-frame box the cloud is cropped to (when the observation has T_base_cam), and the radius around
    # the base's z axis whose points are the robot itself (neither seeds nor obstacles).
    workspace_lower: tuple[float, float, float] = (-0.70, -0.70, -0.05)
    workspace_upper: tuple[float, float, float] = (0.70, 0.70, 0.80)
    robot_base_radius: float = 0.12
    table_distance: float = 0.008
    table_min_fraction: float = 0.15
    normal_radius: float = 0.024
    # The sampling budget, chosen on the evaluation's dev episodes (docs/evaluation.md): 6 in-plane angles
    # lifted as often as 8; 8 seeds, the first at C^T and the rest drawn around it, about as often as 12
    # to 32 random ones in half of 16's sampling time; 4 azimuths and 2 depths lifted less often.
    num_seeds: int = 8
    approach_tilts: tuple[float, ...] = (0.0, 30.0, 60.0)
    approach_azimuths: int = 6
    use_normal_approach: bool = True
    num_angles: int = 6
    depths: tuple[float, ...] = (0.01, 0.02, 0.035)
    margin: float = 0.012
    # How far back along the approach the hand's path must be free (the pre-grasp distance of execution).
    approach_clearance: float = ExecuteConfig.pregrasp_distance
    # Above the *estimated* table plane; a little more than execution's 2 mm above the true table.
    table_clearance: float = 0.005
    # With T_base_cam: keep only grasps whose pose, pre-grasp (approach_clearance back) and lift (reach_lift
    # straight up, execution's lift height) the SR3 reaches, screening up to reach_pool × max_candidates of
    # the NMS survivors, best first.
    check_reach: bool = True
    reach_pool: int = 2
    reach_lift: float = ExecuteConfig.lift_height
    # Fingertips seen from the camera must not lie behind the observed surface by more than this: a single
    # view does not show an object's back, and a jaw "behind" the front face may be inside the object.
    occlusion_tolerance: float = 0.006
    min_points: int = 8
    friction_deg: float = 30.0
    weights: dict[str, float] = field(
        default_factory=lambda: {"antipodal": 0.3, "support": 0.2, "coverage": 0.2, "vertical": 0.2, "width": 0.1}
    )
    nms_distance: float = 0.03
    nms_angle_deg: float = 30.0
    max_candidates: int = 50
    seed: int = 0


@dataclass
class SceneCloud:
    """The cloud the sampler works on, camera frame: ``points`` (N, 3), ``table`` (N,) bool, ``target`` (N,)
    bool (seed-eligible), ``up`` (3,) unit table normal, ``plane_offset``: the table plane is
    ``up · p + plane_offset = 0`` (None when no table was found); ``T_base_cam`` (4, 4) when the camera is
    calibrated to the robot.

    No normals: the sampler estimates them (:func:`estimate_normals` on ``points``) only where its checks
    read them, around its seeds."""

    points: np.ndarray
    table: np.ndarray
    target: np.ndarray
    up: np.ndarray
    plane_offset: float | None = None
    T_base_cam: np.ndarray | None = None


# Column by column: numpy reduces a C-ordered (n, 3) array along its rows (``axis=0``) or across its three
# columns (``axis=1``) many times slower than it reduces or compares each column alone.
def _column_min(a: np.ndarray) -> np.ndarray:
    """``(3,)`` the least value of each column of ``a`` (n, 3)."""
    return np.array([a[:, k].min() for k in range(3)])


def _column_max(a: np.ndarray) -> np.ndarray:
    """``(3,)`` the greatest value of each column of ``a`` (n, 3)."""
    return np.array([a[:, k].max() for k in range(3)])


def _in_box(a: np.ndarray, lower, upper) -> np.ndarray:
    """``(n,)`` whether each row of ``a`` (n, 3) lies within ``lower`` ≤ row ≤ ``upper`` ((3,) each)."""
    return _columns_in_box([a[:, k] for k in range(3)], lower, upper)


def _columns_in_box(columns, lower, upper) -> np.ndarray:
    """:func:`_in_box` of the points whose coordinates are ``columns`` (three (n,) arrays)."""
    ok = (columns[0] >= lower[0]) & (columns[0] <= upper[0])
    for k in (1, 2):
        ok &= (columns[k] >= lower[k]) & (columns[k] <= upper[k])
    return ok


def _voxel_downsample(points: np.ndarray, flags: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean point per voxel; a voxel is flagged when most of its points are."""
    return _voxel_columns([points[:, k] for k in range(3)], flags, voxel)


def _voxel_columns(columns, flags: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_voxel_downsample` of the points whose coordinates are ``columns`` (three (n,) arrays): a column
    at a time, as numpy broadcasts an (n, 3) array against a (3,) one many times slower."""
    i, j, k = (np.floor((c - c.min()) / voxel).astype(np.int64) for c in columns)
    keys = (i * (int(j.max()) + 1) + j) * (int(k.max()) + 1) + k
    # np.unique's (return_inverse) from a stable argsort: half the time of the quicksort np.unique runs, as
    # the keys of a depth image's rows come in long sorted runs. Stable, so bincount below still adds each
    # voxel's points in their original order: the same sums bit for bit.
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    first = np.empty(len(keys), bool)
    first[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    voxel_of = np.cumsum(first) - 1
    counts = np.bincount(voxel_of)
    sums = np.stack([np.bincount(voxel_of, weights=np.take(c, order), minlength=len(counts)) for c in columns],
                    axis=1)
    flag_sum = np.bincount(voxel_of, weights=flags[order].astype(np.float64), minlength=len(counts))
    return sums / counts[:, None], flag_sum / counts >= 0.5


def build_scene_cloud(
    points_cam: np.ndarray,
    config: CandidateConfig | None = None,
    T_base_cam: np.ndarray | None = None,
    target_mask: np.ndarray | None = None,
) -> SceneCloud:
    """Crop, downsample and find the table of a camera-frame cloud ``points_cam`` (N, 3).

    ``target_mask`` (N,) bool marks the points seeds may come from (default: every non-table point).
    """
    cfg = config or CandidateConfig()
    pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    flags = np.ones(len(pts), bool) if target_mask is None else np.asarray(target_mask, bool).reshape(-1)
    with np.errstate(invalid="ignore"):
        keep = (pts[:, 2] > cfg.min_range) & (pts[:, 2] < cfg.max_range)  # NaN (no reading) compares False
    expected_up, T = None, None
    if T_base_cam is not None:
        T = np.asarray(T_base_cam, dtype=np.float64)
        expected_up = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    def in_workspace(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
        if T is None:
            return idx
        base = points[idx] @ T[:3, :3].T + T[:3, 3]
        ok = _in_box(base, cfg.workspace_lower, cfg.workspace_upper)
        return idx[ok & (np.hypot(base[:, 0], base[:, 1]) > cfg.robot_base_radius)]

    on_target = in_workspace(pts, np.flatnonzero(keep & flags)) if target_mask is not None else []
    if len(on_target):
        # Only what the hand can meet around the target matters (and a patch of table for the plane fit):
        # no check looks further than _path_radius from a seed, nor a seed voxel's mean further than a
        # voxel's diagonal from its target pixels. Tested on every pixel before the kept ones are gathered:
        # a few comparisons cost less than gathering all of them and masking again.
        lo, hi = _column_min(pts[on_target]), _column_max(pts[on_target])
        reach = _path_radius(cfg) + np.sqrt(3.0) * cfg.voxel_size
        with np.errstate(invalid="ignore"):
            keep &= _columns_in_box([pts[:, k] for k in range(3)], lo - reach, hi + reach)
    idx = np.flatnonzero(keep)
    # The kept points a coordinate at a time (see _voxel_columns).
    columns = [np.take(pts[:, k], idx) for k in range(3)]
    if len(idx) < 3:
        raise ValueError("no depth points left in the workspace to sample grasps from")
    # Downsampled first: the workspace test then runs on a few voxel centres, not on every pixel.
    pts, flags = _voxel_columns(columns, flags[idx], cfg.voxel_size)
    kept = in_workspace(pts, np.arange(len(pts)))
    pts, flags = pts[kept], flags[kept]
    if len(pts) < 3:
        raise ValueError("no depth points left in the workspace to sample grasps from")

    table = np.zeros(len(pts), bool)
    up = -np.array([0.0, 0.0, 1.0]) if expected_up is None else expected_up
    offset = None
    if len(pts) >= 50:
        n, d, inliers = fit_plane_ransac(pts, cfg.table_distance, 200, cfg.seed)
        # Orient the plane normal toward the camera (origin): that is "up" for a camera above the table.
        if d < 0:
            n, d = -n, -d
        big = inliers >= cfg.table_min_fraction * len(pts)
        aligned = expected_up is None or float(n @ expected_up) > np.cos(np.radians(25))
        if big and aligned:
            up, offset = n, d
            table = pts @ n + d < cfg.table_distance
    return SceneCloud(pts, table, flags & ~table, up / np.linalg.norm(up), offset, T)


def estimate_normals(points: np.ndarray, query: np.ndarray, radius: float, max_nn: int) -> np.ndarray:
    """``(len(query), 3)`` unit normals of ``points[query]`` (``points`` (N, 3), camera frame), oriented toward
    the camera at the origin: the least-variance axis of the (at most) ``max_nn`` nearest points within
    ``radius`` — kNN PCA, as open3d's ``estimate_normals`` with a hybrid search. A point with fewer than
    three neighbours gets the direction to the camera."""
    from scipy.spatial import cKDTree

    q = points[query]
    if len(q) == 0:
        return np.zeros((0, 3))
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)  # built for one query: the cheap build
    dist, nbr = tree.query(q, k=min(max_nn, len(points)), distance_upper_bound=radius)
    dist, nbr = dist.reshape(len(q), -1), nbr.reshape(len(q), -1)
    valid = np.isfinite(dist)
    P = points[np.where(valid, nbr, 0)]  # (n, k, 3)
    w = valid[..., None].astype(np.float64)
    count = np.maximum(w.sum(axis=1), 1.0)  # (n, 1)
    centred = (P - ((P * w).sum(axis=1) / count)[:, None]) * w
    cov = np.einsum("nki,nkj->nij", centred, centred) / count[:, :, None]
    normals = np.linalg.eigh(cov)[1][:, :, 0]
    toward = -q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    few = valid.sum(axis=1) < 3
    normals[few] = toward[few]
    return normals * np.where(np.einsum("ij,ij->i", normals, toward) < 0, -1.0, 1.0)[:, None]


_RANSAC_SAMPLE = 4096  # points the RANSAC hypotheses are ranked on


def fit_plane_ransac(points: np.ndarray, distance: float, iterations: int, seed: int) -> tuple[np.ndarray, float, int]:
    """The plane ``n·x + d = 0`` (unit ``n``) holding the most of ``points`` (N, 3) within ``distance``: the best
    of ``iterations`` planes through three random points (seeded), refitted by least squares to its inliers.

    Our own, not open3d's ``segment_plane``: that one gives other planes for the same seed with another
    OpenMP thread count or in a forked process, which would make evaluation episodes depend on the worker
    count. Returns ``(n, d, number of inliers)``."""
    rng = np.random.default_rng(seed)
    a, b, c = (points[i] for i in rng.integers(0, len(points), size=(3, iterations)))
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    if not ok.any():
        raise ValueError("cannot fit a plane: the points are collinear")
    normals = normals[ok] / length[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])

    # Hypotheses are ranked on a fixed random sample: a table-sized plane's share of it is its share of
    # the cloud to within a percent, at a fraction of the cost; the winner is then refitted on every point.
    sample = points if len(points) <= _RANSAC_SAMPLE else points[rng.choice(len(points), _RANSAC_SAMPLE, replace=False)]
    # In place, and the inliers counted as int32 (the same counts, a third less time than a bool sum).
    signed = sample @ normals.T
    signed += offsets
    counts = np.add.reduce(np.abs(signed, out=signed) < distance, axis=0, dtype=np.int32)
    best = int(np.argmax(counts))
    on = np.abs(points @ normals[best] + offsets[best]) < distance
    # mean(axis=0) of the (n, 3) inliers bit for bit (it adds row after row, as cumsum does), a column at a
    # time: half its cost.
    inlying = points[on]
    centre = np.array([np.cumsum(inlying[:, k])[-1] for k in range(3)]) / len(inlying)
    n = np.linalg.svd(inlying - centre, full_matrices=False)[2][2]
    d = -float(n @ centre)
    count = int((np.abs(points @ n + d) < distance).sum())
    best_count = int(on.sum())
    if count < best_count:
        n, d, count = normals[best], float(offsets[best]), best_count
    return n, d, count


def _perpendicular(a: np.ndarray) -> np.ndarray:
    """A unit vector ⊥ to each row of ``a`` (K, 3)."""
    helper = np.where(np.abs(a[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    p = np.cross(a, helper)
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def _approach_directions(up: np.ndarray, cfg: CandidateConfig) -> np.ndarray:
    """``(K, 3)`` unit approach vectors every seed shares: −up and cones of ``approach_tilts`` around it."""
    down = -up
    ref = _perpendicular(down[None])[0]
    other = np.cross(down, ref)
    dirs = []
    for tilt in cfg.approach_tilts:
        t = np.radians(tilt)
        if tilt == 0:
            dirs.append(down)
            continue
        for k in range(cfg.approach_azimuths):
            phi = 2 * np.pi * k / cfg.approach_azimuths
            dirs.append(np.cos(t) * down + np.sin(t) * (np.cos(phi) * ref + np.sin(phi) * other))
    return np.asarray(dirs)


def _normal_approach(up: np.ndarray, normal: np.ndarray, cfg: CandidateConfig) -> bool:
    """Whether a seed with ``normal`` (3,) is also approached against it (within the tilted cones' reach)."""
    return cfg.use_normal_approach and float(normal @ up) > np.cos(np.radians(max(cfg.approach_tilts) + 1e-6))


def _frames(approaches: np.ndarray, num_angles: int) -> np.ndarray:
    """``(K·A, 3, 3)`` grasp rotations (columns approach, closing, height) for every approach × angle."""
    ref = _perpendicular(approaches)
    other = np.cross(approaches, ref)
    theta = np.pi * np.arange(num_angles) / num_angles
    y = np.cos(theta)[None, :, None] * ref[:, None] + np.sin(theta)[None, :, None] * other[:, None]
    x = np.broadcast_to(approaches[:, None], y.shape)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1).reshape(-1, 3, 3)


_NORMAL_NEIGHBOURS = 24  # max_nn of the normals' kNN PCA
# The hand's path behind the jaws is checked on a cloud this many times coarser: it only has to be empty.
_FAR_VOXEL_FACTOR = 2
_BIN = 0.004  # m: resolution of the occupancy profile along the closing axis


@dataclass
class _SeedGrasps:
    """The grasps of one seed that passed every check: ``score``, ``width``, ``depth`` (m,), ``t`` (m, 3),
    ``R`` (m, 3, 3), and each score term (m,) in ``terms``."""

    score: np.ndarray
    t: np.ndarray
    R: np.ndarray
    width: np.ndarray
    depth: np.ndarray
    terms: dict[str, np.ndarray]


def _floor_divide(a: np.ndarray, b: float) -> np.ndarray:
    """``a // b``, at a sixth of its cost: numpy's float floor division computes the exact floor of the
    quotient through fmod; ``floor(a / b)`` is the same wherever the rounded quotient is not within 1e-9 of
    an integer, and only there is the division floored again the slow way."""
    q = a / b
    out = np.floor(q)
    near = np.flatnonzero(np.abs(q - np.rint(q)) < 1e-9)
    if len(near):
        out[near] = a[near] // b
    return out


def _segment_min(values: np.ndarray, segment: np.ndarray, n: int, fill: float) -> np.ndarray:
    out = np.full(n, fill)
    np.minimum.at(out, segment, values)
    return out


def _frame_pairs(
    P: np.ndarray, N: np.ndarray | None, approaches: np.ndarray, ref: np.ndarray, other: np.ndarray, A: int,
    x_range: tuple[float, float], across: float, heights: tuple[float, float, float],
    cos_friction: float = 1.0, alive: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Neighbours ``P`` (n, 3) (relative to the seed; normals ``N`` or None) as (frame, neighbour) pairs in
    grasp coordinates x (approach), y (closing), z (height): those within ``x_range`` along the approach,
    ``across`` of its axis and, with ``heights = (z_max, x_front, z_front)``, ``z_max`` in height (``z_front``
    beyond ``x_front`` along the approach), for frames ``f = approach · A + angle`` (only the ``alive``
    (K·A,) ones if given).

    The frame of angle θ has y = cos θ·ref + sin θ·other and z = x × y = cos θ·other − sin θ·ref (see
    :func:`_frames`; ``ref``, ``other`` (K, 3) per approach), so a pair's coordinates under every angle come
    from two dot products. Returns ``(x, y, z, frame, good)``: (m,) each but ``good``, a function giving for
    pair indices ``i`` whether their normals lie within the friction cone of the closing axis (None
    without normals)."""
    K = len(approaches)
    # One product gives every neighbour's coordinates along each approach and its angle-0 y and z axes.
    proj = (P @ np.concatenate([approaches, ref, other]).T).T  # (3K, n)
    along, on_ref, on_other = proj[:K], proj[K : 2 * K], proj[2 * K :]
    radial2 = np.einsum("ij,ij->i", P, P)[None] - along**2
    inside = (along >= x_range[0]) & (along <= x_range[1]) & (radial2 <= across**2)
    if alive is not None:
        inside &= alive.reshape(K, A).any(axis=1)[:, None]
    ki, pi = np.nonzero(inside)
    x_pair, p_ref, p_other = along[ki, pi], on_ref[ki, pi], on_other[ki, pi]
    theta = np.pi * np.arange(A) / A
    cos, sin = np.cos(theta), np.sin(theta)
    # Angle-major (A, m): numpy broadcasts over a long last axis many times faster than over one of A.
    z_all = p_other * cos[:, None] - p_ref * sin[:, None]  # (A, m)
    z_max, x_front, z_front = heights
    keep = np.abs(z_all) <= np.where(x_pair > x_front, z_front, z_max)
    if alive is not None:
        keep &= alive.reshape(K, A)[ki].T
    # The kept (angle, pair) from flat indices: np.nonzero of a 2-D mask, or masking a broadcast array, is
    # several times slower. Angle-major order.
    flat = np.flatnonzero(keep)
    angle, e = np.divmod(flat, keep.shape[1])
    frame = ki[e] * A + angle
    x, z = x_pair[e], z_all.reshape(-1)[flat]
    y = p_ref[e] * cos[angle] + p_other[e] * sin[angle]
    good = None
    if N is not None:
        n_proj = (N @ np.concatenate([ref, other]).T).T  # (2K, n)

        def good(i: np.ndarray) -> np.ndarray:
            # Only for the pairs the score reads, a fraction of them.
            a, k, n = angle[i], ki[e[i]], pi[e[i]]
            return cos_friction < np.abs(n_proj[k, n] * cos[a] + n_proj[K + k, n] * sin[a])
    return x, y, z, frame, good


def _hand_extent(cfg: CandidateConfig) -> tuple[float, float, float]:
    """The hand's half-extent across the approach axis; how far behind a seed the finger roots lie at the
    shallowest grasp; and the radius around a seed holding every point the jaw tests of
    :func:`_evaluate_seed` see (fingertips at the deepest grasp back to those finger roots)."""
    g = cfg.gripper
    across = float(np.hypot(max(g.palm_width, g.max_width + 2 * g.finger_thickness) / 2,
                            max(g.palm_depth, g.finger_height) / 2))
    near_back = g.finger_length - min(cfg.depths)
    return across, near_back, float(np.hypot(across, max(near_back, max(cfg.depths))))


def _sweep_back(cfg: CandidateConfig) -> float:
    """How far back along the approach from the fingertips the hand sweeps: fingers, palm and
    ``approach_clearance`` behind it."""
    g = cfg.gripper
    return g.finger_length + g.palm_thickness + cfg.approach_clearance


def _path_radius(cfg: CandidateConfig) -> float:
    """The radius around a seed holding every point any check of :func:`_evaluate_seed` sees: the hand's
    path (:func:`_sweep_back`) at the shallowest grasp."""
    return float(np.hypot(_hand_extent(cfg)[0], _sweep_back(cfg) - min(cfg.depths)))


def _evaluate_seed(
    points: np.ndarray, normals: np.ndarray, nbr: np.ndarray, far_points: np.ndarray, far_tree, seed: np.ndarray,
    up: np.ndarray, plane_offset: float | None, cfg: CandidateConfig, approaches: np.ndarray, rotations: np.ndarray,
    cos_friction: float,
) -> _SeedGrasps | None:
    """Every (approach × in-plane angle × depth) grasp at ``seed`` (3,) that passes the checks, with its score;
    ``approaches`` (K, 3) and their ``rotations`` (K, A, 3, 3) (:func:`_frames`).

    ``points``/``normals`` (N, 3) are the obstacles (the scene minus the table), ``nbr`` the indices of
    those within :func:`_hand_extent`'s radius of the seed (only their normals are read), ``far_points``
    (M, 3) the same at a coarser voxel size (``far_tree``) for the hand's path behind the jaws.
    Frames are indexed ``f = approach · A + angle`` (A in-plane angles) and each check is one batched pass
    over flat (frame, neighbour) pairs, kept only where the check can still matter: the occupancy profile
    sees the thin slab between the jaws, the collision tests only frames whose cluster fits the gripper and
    whose hand clears the table.
    Returns None when no grasp passes.
    """
    g = cfg.gripper
    across, near_back, _ = _hand_extent(cfg)
    back = _sweep_back(cfg)
    half = g.max_width / 2 + g.finger_thickness
    ft, fh = g.finger_thickness, g.finger_height / 2
    depth_list = np.asarray(cfg.depths, dtype=np.float64)
    d_lo, d_hi = float(depth_list.min()), float(depth_list.max())
    depths = depth_list[None, :]  # (1, D)
    depth_col = depth_list[:, None]  # (D, 1)
    D = len(depth_list)
    nb = int(np.ceil(2 * half / _BIN))
    gap_bins = int(np.ceil((ft + 2 * cfg.margin) / _BIN))
    centre_bin = int(half // _BIN)
    K, A = rotations.shape[:2]
    z_max = max(fh, g.palm_depth / 2)

    # Pairs near the jaws (from the fingertips back to the finger roots at the shallowest depth) come from
    # the fine cloud; the collision tests further back along the approach, from the coarse one and only
    # for frames still alive after the jaw tests.
    ref, other = rotations[:, 0, :, 1], rotations[:, 0, :, 2]  # (K, 3): y and z of angle 0
    # Beyond the palm's face at the deepest grasp only the fingers pass: there, only a finger's height.
    heights = (z_max, d_hi - g.finger_length, fh)
    x, y, z, frame_of, good = _frame_pairs(points[nbr] - seed, normals[nbr], approaches, ref, other, A,
                                           (-near_back, d_hi), across, heights, cos_friction)
    if len(x) == 0:
        return None
    F = K * A
    FD = F * D

    # Occupancy profile along the closing axis of the slab swept by the fingers; the cluster is the run
    # around the seed between gaps a finger (plus margins) fits into. Pairs (depth, e) below: depth-major,
    # as numpy broadcasts over a long last axis many times faster than over a last axis of D.
    near_z = np.abs(z) < fh
    s = np.flatnonzero(near_z & (x >= d_lo - g.finger_length) & (x <= d_hi) & (np.abs(y) < half))
    xs_, ys_, fs_ = x[s], y[s], frame_of[s]
    slab = (xs_ >= depth_col - g.finger_length) & (xs_ <= depth_col)  # (D, n_s)
    b = np.clip(_floor_divide(ys_ + half, _BIN).astype(int), 0, nb - 1)  # (n_s,)
    fd = fs_ * D + np.arange(D)[:, None]  # (D, n_s) frame × depth index
    hits = np.bincount((fd * nb + b)[slab], minlength=FD * nb).reshape(FD, nb)
    empty = hits == 0
    start = np.concatenate([np.ones((FD, 1), bool), empty[:, 1:] != empty[:, :-1]], axis=-1)
    run = np.cumsum(start, axis=-1)
    # Each bin's run length: counts per (frame × depth, run) by bincount on flat indices, read back at them
    # (np.add.at's and np.take_along_axis's 2-D indices are several times slower).
    run_at = np.arange(FD)[:, None] * (nb + 1) + run
    run_len = np.bincount(run_at.reshape(-1), minlength=FD * (nb + 1))
    sep = empty & (run_len[run_at] >= gap_bins)
    bins = np.arange(nb)
    left = np.where(sep & (bins < centre_bin), bins, -1).max(axis=-1)
    right = np.where(sep & (bins > centre_bin), bins, nb).min(axis=-1)
    inside = slab & (b > left[fd]) & (b < right[fd])
    # Flat indices again (see _frame_pairs): the inside (depth, e) and each one's e.
    at = np.flatnonzero(inside)
    in_e = at % inside.shape[1]
    in_fd, in_y = fd.reshape(-1)[at], ys_[in_e]
    count = np.bincount(in_fd, minlength=FD)
    y_lo = _segment_min(in_y, in_fd, FD, np.inf)
    y_hi = -_segment_min(-in_y, in_fd, FD, np.inf)
    width = y_hi - y_lo + 2 * cfg.margin
    ok = (count >= cfg.min_points) & (width <= g.max_width)
    if not ok.any():
        return None
    c = np.where(ok, (y_lo + y_hi) / 2, 0.0)
    w = np.where(ok, width, 0.0)

    if plane_offset is not None:
        # Lowest finger and palm corners above the table plane (heights along ``up``); first, as it needs no
        # points and spares the collision tests below the frames it rules out.
        h0 = float(up @ seed) + plane_offset
        ua = (approaches @ up)[:, None, None]  # (K, 1, 1)
        uy = (rotations[..., 1] @ up)[..., None]  # (K, A, 1)
        uz = (rotations[..., 2] @ up)[..., None]
        d3 = depths[None]  # (1, 1, D)
        ck, wk = c.reshape(K, A, D), w.reshape(K, A, D)
        finger_y = np.minimum((ck - wk / 2 - ft) * uy, (ck + wk / 2 + ft) * uy)
        finger = h0 + np.minimum(ua * d3, ua * (d3 - g.finger_length)) + finger_y - np.abs(uz) * fh
        palm_low = (h0 + np.minimum(ua * (d3 - g.finger_length), ua * (d3 - g.finger_length - g.palm_thickness))
                    + ck * uy - np.abs(uy) * g.palm_width / 2 - np.abs(uz) * g.palm_depth / 2)
        ok &= ((finger >= cfg.table_clearance) & (palm_low >= cfg.table_clearance)).reshape(-1)

    # Finger columns (everything a finger passes through from its start pose to the grasp) and the palm
    # column must be empty; only frames still ok are tested.
    alive = ok.reshape(F, D).any(axis=1)
    if not alive.any():
        return None
    far_nbr = np.asarray(far_tree.query_ball_point(seed, _path_radius(cfg)), dtype=int)
    fx, fy, fz, f_frame, _ = _frame_pairs(far_points[far_nbr] - seed, None, approaches, ref, other, A,
                                          (d_lo - back, -near_back), across, heights, alive=alive)
    x, y, z, frame_of = (np.concatenate(v) for v in ((x, fx), (y, fy), (z, fz), (frame_of, f_frame)))
    near_z = np.abs(z) < fh
    live = alive[frame_of]
    e = np.flatnonzero(live & near_z & (x >= d_lo - g.finger_length - cfg.approach_clearance))
    xe, fde = x[e], frame_of[e] * D + np.arange(D)[:, None]  # (D, n_e) as above
    yc, we = np.abs(y[e] - c[fde]), w[fde]
    col = (xe >= depth_col - g.finger_length - cfg.approach_clearance) & (xe <= depth_col)
    ok &= np.bincount(fde[col & (yc >= we / 2) & (yc <= we / 2 + ft)], minlength=FD) == 0
    live = ok.reshape(F, D).any(axis=1)[frame_of]
    e = np.flatnonzero(live & (np.abs(z) <= g.palm_depth / 2) & (x <= d_hi - g.finger_length))
    xe, fde = x[e], frame_of[e] * D + np.arange(D)[:, None]
    palm_x = depth_col - g.finger_length
    palm = (xe <= palm_x) & (xe >= palm_x - g.palm_thickness - cfg.approach_clearance)
    ok &= np.bincount(fde[palm & (np.abs(y[e] - c[fde]) <= g.palm_width / 2)], minlength=FD) == 0
    ok = ok.reshape(K, A, D)
    ki, ai, di = np.nonzero(ok)
    if len(ki) == 0:
        return None
    chosen = (ki * A + ai) * D + di
    # Antipodal: share of the points near each jaw whose normal lies in its friction cone; the better jaw
    # counts fully, the other half (a single view rarely sees both contact faces).
    y_lo, y_hi, cf = y_lo[chosen], y_hi[chosen], c[chosen]
    slot = np.full(FD, -1)
    slot[chosen] = np.arange(len(chosen))
    j = slot[in_fd]
    keep = j >= 0
    j, yj = j[keep], in_y[keep]
    ycs = yj - cf[j]
    span = y_hi - y_lo
    band = 0.25 * span + 0.004
    gj = good(s[in_e[keep]])
    sides = []
    for jaw in (ycs <= -span[j] / 2 + band[j], ycs >= span[j] / 2 - band[j]):
        n_jaw = np.bincount(j[jaw], minlength=len(chosen))
        sides.append(np.bincount(j[jaw & gj], minlength=len(chosen)) / np.maximum(n_jaw, 1))
    antipodal = (np.maximum(*sides) + 0.5 * np.minimum(*sides)) / 1.5
    x_min = _segment_min(xs_[in_e[keep]], j, len(chosen), np.inf)
    d_chosen = depth_list[di]
    width = width[chosen]
    terms = {
        "antipodal": antipodal,
        "support": np.minimum(count[chosen] / 60.0, 1.0),
        "coverage": np.clip((d_chosen - x_min) / g.finger_length, 0.0, 1.0),
        "vertical": np.maximum(approaches @ -up, 0.0)[ki],
        "width": 1.0 - width / g.max_width,
    }
    score = sum(cfg.weights.get(k, 0.0) * v for k, v in terms.items())
    R = rotations[ki, ai]
    return _SeedGrasps(score, seed + cf[:, None] * R[:, :, 1], R, width, d_chosen, terms)


def _visible_fingertips(t: np.ndarray, R: np.ndarray, w: np.ndarray, d: np.ndarray, depth: np.ndarray,
                        intrinsics, tolerance: float, geometry: GripperGeometry) -> np.ndarray:
    """``(N,)`` bool: both fingertips of grasps (t (N, 3), R (N, 3, 3), width, depth (N,)) lie in front of
    (or near) the observed depth image."""
    off_y = (w / 2 + geometry.finger_thickness / 2)[:, None]
    pts = []
    for x in (d - 0.004, d - geometry.finger_length / 2):
        for sign in (1.0, -1.0):
            pts.append(t + x[:, None] * R[:, :, 0] + sign * off_y * R[:, :, 1])
    pts = np.stack(pts, axis=1)  # (N, 4, 3) camera frame
    z = pts[..., 2]
    ok = z > 1e-3
    uv = intrinsics.project(np.where(ok[..., None], pts, 1.0))
    col = np.clip(np.rint(uv[..., 0]).astype(int), 0, intrinsics.width - 1)
    row = np.clip(np.rint(uv[..., 1]).astype(int), 0, intrinsics.height - 1)
    inside = ok & (uv[..., 0] >= -0.5) & (uv[..., 0] < intrinsics.width - 0.5) & (uv[..., 1] >= -0.5)
    inside &= uv[..., 1] < intrinsics.height - 0.5
    observed = np.where(inside, depth[row, col], 0.0)
    known = np.isfinite(observed) & (observed > 0)
    hidden = known & (z > observed + tolerance)
    return ~hidden.any(axis=1)


def _reachable(t: np.ndarray, R: np.ndarray, depth: np.ndarray, T_base_cam: np.ndarray, back: float,
               lift: float) -> np.ndarray:
    """``(N,)`` bool: the SR3 reaches the tool pose of each camera-frame grasp, its pre-grasp (``back`` along
    the approach) and its lift (``lift`` up in the base frame)."""
    from pipeline.robot import sr3

    n = len(t)
    T = np.tile(np.eye(4), (3 * n, 1, 1))
    R_tool = R @ GRASPNET_TO_TOOL
    tips = t + depth[:, None] * R[:, :, 0]
    T[:, :3, :3] = np.concatenate([R_tool, R_tool, R_tool])
    T[:, :3, 3] = np.concatenate([tips, tips - back * R[:, :, 0], tips])
    T = T_base_cam @ T
    T[2 * n :, 2, 3] += lift
    return sr3.reachable(T).reshape(3, n).all(axis=0)


def _nms_indices(t: np.ndarray, R: np.ndarray, score: np.ndarray, distance: float, angle_deg: float) -> np.ndarray:
    """Indices kept by greedy NMS, best score first."""
    order = np.argsort(-score, kind="stable")
    R = R[order]
    limit = np.radians(angle_deg)
    # One array per coordinate: the distances are then a few whole-array operations (see _column_min).
    x, y, z = (np.ascontiguousarray(t[order, k]) for k in range(3))
    alive = np.ones(len(order), bool)
    kept = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        kept.append(i)
        rest = i + 1 + np.flatnonzero(alive[i + 1 :])
        dx, dy, dz = x[rest] - x[i], y[rest] - y[i], z[rest] - z[i]
        near = rest[np.sqrt(dx * dx + dy * dy + dz * dz) < distance]
        if len(near):
            alive[near[orientation_distance(R[i], R[near]) < limit]] = False
    return order[np.asarray(kept, dtype=int)]


def nms(grasps: list[Grasp], distance: float = 0.03, angle_deg: float = 30.0) -> list[Grasp]:
    """Greedy non-maximum suppression (highest score first): drop grasps within ``distance`` m and
    ``angle_deg`` (180°-symmetric) of a kept one."""
    if not grasps:
        return []
    idx = _nms_indices(np.stack([g.t for g in grasps]), np.stack([g.R for g in grasps]),
                       np.array([g.score for g in grasps]), distance, angle_deg)
    return [grasps[i] for i in idx]


def candidates_from_cloud(
    cloud: SceneCloud,
    config: CandidateConfig | None = None,
    attention_center: np.ndarray | None = None,
    attention_sigma: float | None = None,
    depth: np.ndarray | None = None,
    intrinsics=None,
) -> list[Grasp]:
    """Sample, check, score and NMS grasps on a prepared :class:`SceneCloud`; camera frame, best first.

    With the organised ``depth`` (H, W) m and its ``intrinsics``, grasps whose fingertips the camera sees
    as behind the observed surface are dropped (see ``CandidateConfig.occlusion_tolerance``).
    """
    from scipy.spatial import cKDTree

    cfg = config or CandidateConfig()
    eligible = np.flatnonzero(cloud.target)
    if len(eligible) == 0:
        return []
    rng = np.random.default_rng(cfg.seed)
    weights = np.ones(len(eligible))
    if attention_center is not None:
        if attention_sigma is None:
            raise ValueError("Gaussian attention needs attention_sigma with attention_center")
        weights = gaussian_attention(cloud.points[eligible], np.asarray(attention_center, float), attention_sigma)
        weights = weights + 1e-12
    n = min(cfg.num_seeds, len(eligible))
    if attention_center is not None:
        # The point nearest the attention centre is always a seed, the others are drawn around it: with a
        # few seeds a random draw can leave C^T itself untried.
        first = int(np.argmax(weights))
        seeds = eligible[first : first + 1]
        if n > 1:
            rest, w = np.delete(eligible, first), np.delete(weights, first)
            seeds = np.concatenate([seeds, rng.choice(rest, size=n - 1, replace=False, p=w / w.sum())])
    else:
        seeds = rng.choice(eligible, size=n, replace=False, p=weights / weights.sum())
    obstacle = np.flatnonzero(~cloud.table)
    points = cloud.points[obstacle]
    # Both trees below are built for a few queries: the cheap build (about half the time of a balanced one).
    # The neighbours' order is the tree's, which no check depends on (counts, minima and maxima only).
    seed_tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    seed_nbr = [np.asarray(n, dtype=int) for n in
                seed_tree.query_ball_point(cloud.points[seeds], _hand_extent(cfg)[2], return_sorted=False)]
    # Normals only of the points the checks read them from (the seeds are among their own neighbours),
    # each from its neighbourhood in the whole cloud, table included.
    used = np.unique(np.concatenate(seed_nbr))
    normals = np.zeros_like(points)
    normals[used] = estimate_normals(cloud.points, obstacle[used], cfg.normal_radius, _NORMAL_NEIGHBOURS)
    seed_normals = normals[np.searchsorted(obstacle, seeds)]
    far_points = _voxel_downsample(points, np.ones(len(points), bool), _FAR_VOXEL_FACTOR * cfg.voxel_size)[0]
    far_tree = cKDTree(far_points, balanced_tree=False, compact_nodes=False)
    cos_friction = np.cos(np.radians(cfg.friction_deg))
    found = []
    shared = _approach_directions(cloud.up, cfg)
    shared_frames = _frames(shared, cfg.num_angles).reshape(len(shared), cfg.num_angles, 3, 3)
    # Every seed's frames against its normal at once (row by row the same numbers as one at a time).
    normal_frames = _frames(-seed_normals, cfg.num_angles).reshape(len(seeds), cfg.num_angles, 3, 3)
    for s, nbr, normal, own in zip(seeds, seed_nbr, seed_normals, normal_frames, strict=True):
        approaches, rotations = shared, shared_frames
        if _normal_approach(cloud.up, normal, cfg):
            approaches = np.concatenate([shared, -normal[None]])
            rotations = np.concatenate([shared_frames, own[None]])
        seed_grasps = _evaluate_seed(points, normals, nbr, far_points, far_tree, cloud.points[s], cloud.up,
                                     cloud.plane_offset, cfg, approaches, rotations, cos_friction)
        if seed_grasps is not None:
            found.append(seed_grasps)
    if not found:
        return []
    score = np.concatenate([f.score for f in found])
    t = np.concatenate([f.t for f in found])
    R = np.concatenate([f.R for f in found])
    width = np.concatenate([f.width for f in found])
    grasp_depth = np.concatenate([f.depth for f in found])
    terms = {k: np.concatenate([f.terms[k] for f in found]) for k in found[0].terms}
    if attention_center is not None:
        attention = gaussian_attention(t, np.asarray(attention_center, float), attention_sigma)
        score = score * attention
        terms["attention"] = attention
    keep = np.ones(len(score), bool)
    if depth is not None and intrinsics is not None:
        keep = _visible_fingertips(t, R, width, grasp_depth, np.asarray(depth, np.float64), intrinsics,
                                   cfg.occlusion_tolerance, cfg.gripper)
    idx = np.flatnonzero(keep)
    chosen = idx[_nms_indices(t[idx], R[idx], score[idx], cfg.nms_distance, cfg.nms_angle_deg)]
    if cfg.check_reach and cloud.T_base_cam is not None:
        # The best max_candidates first; the rest of the pool only when some of those are out of reach.
        pool, m = chosen[: cfg.reach_pool * cfg.max_candidates], cfg.max_candidates
        chosen = pool[:0]
        for part in (pool[:m], pool[m:]):
            if len(part) and len(chosen) < m:
                ok = _reachable(t[part], R[part], grasp_depth[part], cloud.T_base_cam, cfg.approach_clearance,
                                cfg.reach_lift)
                chosen = np.concatenate([chosen, part[ok]])
    chosen = chosen[: cfg.max_candidates]
    return [Grasp(t=t[i], R=R[i], width=float(width[i]), depth=float(grasp_depth[i]), score=float(score[i]),
                  height=cfg.gripper.finger_height,
                  extras={"terms": {k: float(v[i]) for k, v in terms.items()}, "source": "geometric"})
            for i in chosen]


def generate_candidates(
    observation: Observation,
    config: CandidateConfig | None = None,
    attention_center: np.ndarray | None = None,
    attention_sigma: float | None = None,
    object_mask: np.ndarray | None = None,
) -> list[Grasp]:
    """Geometric grasp candidates for an RGB-D observation.

    Args:
        observation: depth (+ intrinsics; ``T_base_cam`` enables the base-frame workspace crop and the
            expected table normal).
        config: :class:`CandidateConfig`.
        attention_center: ``(3,)`` camera-frame C^T: seeds are drawn and scores weighted by a Gaussian of
            width ``attention_sigma`` (m) around it.
        object_mask: ``(H, W)`` bool: seeds only on these pixels (the collision cloud is still the whole scene).

    Returns:
        Up to ``config.max_candidates`` grasps, camera frame, sorted by score (best first); empty when no
        grasp passes the checks. ``extras['terms']`` holds each score term; ``extras['timing']`` (on the
        first grasp) the seconds spent preparing the cloud and sampling.
    """
    cfg = config or CandidateConfig()
    t0 = time.perf_counter()
    points = depth_to_points(observation.depth, observation.intrinsics)
    mask = None
    if object_mask is not None:
        mask = np.asarray(object_mask, bool)
        if mask.shape != observation.depth.shape:
            raise ValueError(f"object_mask is {mask.shape}, the observation's depth is {observation.depth.shape}")
        mask = mask.reshape(-1)
    cloud = build_scene_cloud(points.reshape(-1, 3), cfg, observation.T_base_cam, mask)
    t1 = time.perf_counter()
    grasps = candidates_from_cloud(cloud, cfg, attention_center, attention_sigma, observation.depth,
                                   observation.intrinsics)
    if grasps:
        grasps[0].extras["timing"] = {"cloud": t1 - t0, "sample": time.perf_counter() - t1}
    return grasps


def candidates_from_graspnet(
    source: np.ndarray | str | Path,
    max_width: float = WHEELTEC_120.max_width,
    attention_center: np.ndarray | None = None,
    attention_sigma: float | None = None,
    nms_distance: float = 0.03,
    nms_angle_deg: float = 30.0,
) -> list[Grasp]:
    """The slot for learned generators: HGGD / AnyGrasp output as a graspnetAPI ``(N, 17)`` array (or the
    ``.npy`` that ``GraspGroup.save_npy`` writes), camera frame.

    Widths are clipped to the gripper's, scores optionally weighted by the Gaussian attention around C^T
    (the paper's use of HGGD), then NMS and sorting as for the geometric candidates.
    """
    if isinstance(source, str | Path):
        path = Path(source)
        try:
            array = np.load(path)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable graspnetAPI .npy grasp array ({exc})") from exc
    else:
        array = np.asarray(source)
    grasps = grasps_from_array(array)
    for g in grasps:
        g.width = float(min(g.width, max_width))
        g.extras["source"] = "graspnet"
        if attention_center is not None:
            if attention_sigma is None:
                raise ValueError("Gaussian attention needs attention_sigma with attention_center")
            g.score *= float(gaussian_attention(g.t, np.asarray(attention_center, float), attention_sigma))
    return nms(grasps, nms_distance, nms_angle_deg)
