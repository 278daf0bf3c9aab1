"""The weight-free default backend: object-mask geometry, registration and classical descriptors.

Nothing to download; numpy + OpenCV only. Built for the two things the runtime asks of it.

**Global embedding** (image re-ranking): shape of the object mask in its own principal-axis frame (a
16 × 16 occupancy canvas averaged over the four axis flips, log Hu moments, elongation, solidity, fill),
an HSV colour histogram inside the mask, and a gradient-orientation histogram relative to the major axis.
Every block is invariant to rotation, scale and translation of the object in the crop.

**Dense correspondence** (affordance transfer): the two objects are first *registered*. Each mask's
centroid, √area and principal axes give a normalised object frame; the source frame is then aligned to the
target frame by testing the frame's ambiguities (180° turn, reflection; a full rotation sweep for round
masks), scored by mask IoU plus colour and edge agreement on a normalised canvas, and refined with an
affine ECC on blurred masks. Every pixel of both images is then described (on demand: the transfer only
asks for the cells it samples) in the *target's* normalised frame by random Fourier features (a Gaussian
kernel under cosine similarity) of

- its registered position (units of √area),
- its signed distance to the mask boundary,
- the local mask density around it (thin handle vs solid body),
- its blurred CIE-Lab colour (a small weight: instances differ in colour).

so cosine nearest neighbour (the DIFT rule used by :mod:`pipeline.transfer`) lands at the registered
position, pulled onto matching local structure. Under a similarity transform the registration is exact up
to sampling and the transfer error is about a pixel (see ``tests/runtime/test_transfer.py``). Masks that
are not given are estimated: from depth when present (pixels in front of a plane fitted to the crop's
border), otherwise by GrabCut from a central rectangle.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from membank.segment import mask_in_front_of_plane, pick_component
from pipeline.features.base import DenseFeatures, ImageView, LazyDenseFeatures

WORK_SIZE = 160  # long side of the working resolution of dense features, pixels
CANVAS = 64  # side of the normalised registration canvas, cells
MIN_MASK_PIXELS = 16  # at the working resolution; fewer is no shape to register

# Random Fourier feature bandwidths (kernel length scales) and block weights; lengths in units of √area.
POSITION_SCALE = 0.10
DISTANCE_SCALE = 0.05
DENSITY_SCALE = 0.12
COLOUR_SCALE = 0.15
BLOCK_WEIGHTS = {"position": 1.0, "distance": 0.5, "density": 0.5, "colour": 0.35}
N_FREQUENCIES = 32
DENSITY_RADIUS = 0.12  # Gaussian sigma of the local density, in units of √area
# Registration score = mask IoU + these weights × colour / edge agreement inside the overlap.
REGISTRATION_COLOUR = 1.0
REGISTRATION_EDGES = 0.5
REFINED_HYPOTHESES = 3


@dataclass
class ObjectFrame:
    """Normalised frame of a mask: ``n = R(−θ)(p − c) / s`` maps pixels to object coordinates."""

    centre: np.ndarray
    angle: float
    scale: float
    elongation: float

    def to_object(self) -> np.ndarray:
        """``(3, 3)`` homogeneous pixel → object-coordinate map."""
        c, s = np.cos(-self.angle), np.sin(-self.angle)
        R = np.array([[c, -s], [s, c]]) / self.scale
        M = np.eye(3)
        M[:2, :2] = R
        M[:2, 2] = -R @ self.centre
        return M


def object_frame(mask: np.ndarray) -> ObjectFrame:
    """Centroid, major-axis angle, √area and axis ratio of a boolean mask."""
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    if m["m00"] < 4:
        raise ValueError("object mask is empty (fewer than 4 pixels)")
    centre = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    mu20, mu02, mu11 = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
    angle = 0.5 * np.arctan2(2 * mu11, mu20 - mu02)
    spread = np.sqrt(4 * mu11**2 + (mu20 - mu02) ** 2)
    major, minor = (mu20 + mu02 + spread) / 2, (mu20 + mu02 - spread) / 2
    return ObjectFrame(centre, float(angle), float(np.sqrt(m["m00"])), float(np.sqrt(major / max(minor, 1e-9))))


def estimate_mask(image: np.ndarray, depth: np.ndarray | None = None, seed: np.ndarray | None = None) -> np.ndarray:
    """``(H, W)`` bool guess of the object in an object-centred crop.

    With depth: pixels more than 1 cm in front of the plane fitted (RANSAC on inverse depth, which is affine in
    pixels for a plane) to the crop's border ring. Without: GrabCut initialised with the central 84 %
    rectangle. Of the connected parts, the one under ``seed`` (u, v) (e.g. the pointed pixel) or, failing
    that, the nearest to it; without a seed, the largest central one. Falls back to the whole crop when
    neither finds anything.
    """
    h, w = image.shape[:2]
    mask = None
    if depth is not None:
        mask = mask_in_front_of_plane(np.asarray(depth, dtype=np.float64), seed)
    if mask is None or mask.sum() < 0.002 * h * w:
        mask = _mask_from_grabcut(image, seed)
    if mask is None or mask.sum() < 0.002 * h * w:
        mask = np.ones((h, w), bool)
    return mask


def _mask_from_grabcut(image: np.ndarray, seed: np.ndarray | None) -> np.ndarray | None:
    h, w = image.shape[:2]
    if min(h, w) < 8:
        return None
    scale = min(1.0, 128 / max(h, w))
    small = cv2.resize(image, (max(8, round(w * scale)), max(8, round(h * scale))), interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    rect = (round(0.08 * sw), round(0.08 * sh), round(0.84 * sw), round(0.84 * sh))
    gc = np.zeros((sh, sw), np.uint8)
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    try:
        cv2.grabCut(cv2.cvtColor(small, cv2.COLOR_RGB2BGR), gc, rect, bgd, fgd, 4, cv2.GC_INIT_WITH_RECT)
    except cv2.error:
        return None
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    fg = cv2.resize(fg, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    return pick_component(fg, seed)


@functools.lru_cache(maxsize=64)
def _frequencies(dims: int, length: float, seed: int) -> np.ndarray:
    """``(F, dims)`` float32 random frequencies of the Gaussian kernel of length scale ``length`` (read-only)."""
    omega = np.random.default_rng(seed).normal(0.0, 1.0 / length, size=(N_FREQUENCIES, dims)).astype(np.float32)
    omega.flags.writeable = False
    return omega


def _rff(values: np.ndarray, length: float, seed: int) -> np.ndarray:
    """Random Fourier features ``(k, 2F)`` float32 of ``values (k, D)``: dot products ≈ exp(−‖Δ‖²/2ℓ²)."""
    phase = _frequencies(values.shape[1], length, seed) @ values.T
    out = np.empty((2 * N_FREQUENCIES, len(values)), np.float32)
    np.cos(phase, out=out[:N_FREQUENCIES])
    np.sin(phase, out=out[N_FREQUENCIES:])
    out *= np.float32(1.0 / np.sqrt(N_FREQUENCIES))
    return out.T


def _working(view: ImageView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image and mask resized so the long side is :data:`WORK_SIZE`, and the full-size mask (estimated when
    the view has none)."""
    h, w = view.image.shape[:2]
    mask = view.mask if view.mask is not None and view.mask.any() else estimate_mask(view.image, view.depth)
    s = WORK_SIZE / max(h, w)
    size = (max(4, round(w * s)), max(4, round(h * s)))
    img = cv2.resize(view.image, size, interpolation=cv2.INTER_AREA)
    m = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    if m.sum() < MIN_MASK_PIXELS:
        m = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0
    if m.sum() < MIN_MASK_PIXELS:  # a sliver: no shape to register, use the whole crop
        m = np.ones_like(m)
    return img, m, mask


def _lab(img: np.ndarray) -> np.ndarray:
    lab = cv2.cvtColor(img.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    return lab / np.array([100.0, 128.0, 128.0], np.float32)


def _canvas_map(frame: ObjectFrame, extent: float) -> np.ndarray:
    """``(2, 3)`` affine: working-image pixels → canvas cells covering object coordinates [−extent, extent]²."""
    k = CANVAS / (2 * extent)
    to_canvas = np.array([[k, 0, CANVAS / 2 - 0.5], [0, k, CANVAS / 2 - 0.5], [0, 0, 1]])
    return (to_canvas @ frame.to_object())[:2]


def _hypotheses(elongations: tuple[float, float]) -> list[np.ndarray]:
    """Canvas-plane linear maps to try: the principal-axis ambiguities, or a full sweep for round masks."""
    round_mask = min(elongations) < 1.25
    angles = np.deg2rad(np.arange(0, 360, 15)) if round_mask else np.array([0.0, np.pi])
    flips = (np.eye(2), np.diag([1.0, -1.0]))
    return [np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ f for a in angles for f in flips]


def _about_centre(L: np.ndarray) -> np.ndarray:
    c = np.array([CANVAS / 2 - 0.5, CANVAS / 2 - 0.5])
    return np.hstack([L, (c - L @ c)[:, None]])


class OfflineBackend:
    """Weight-free embedder and dense matcher (see the module docs). ``reflections``: allow mirrored matches."""

    name = "offline"

    def __init__(self, reflections: bool = True, refine: bool = True, seed: int = 0):
        self.reflections = reflections
        self.refine = refine
        self.seed = seed

    # ------------------------------------------------------------------ global embedding
    def embed(self, images: Sequence[np.ndarray], masks: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
        masks = list(masks) if masks is not None else [None] * len(images)
        if len(masks) != len(images):
            raise ValueError(f"{len(images)} images but {len(masks)} masks")
        return np.stack([self._embed_one(ImageView(img, m)) for img, m in zip(images, masks, strict=True)])

    def _embed_one(self, view: ImageView) -> np.ndarray:
        img, m, _ = _working(view)
        frame = object_frame(m)
        extent = _extent(m, frame)
        M = _canvas_map(frame, extent)
        canvas = cv2.warpAffine(m.astype(np.float32), M, (CANVAS, CANVAS), flags=cv2.INTER_LINEAR)
        canvas = cv2.resize(canvas, (16, 16), interpolation=cv2.INTER_AREA)
        shape = (canvas + canvas[::-1] + canvas[:, ::-1] + canvas[::-1, ::-1]) / 4
        hu = cv2.HuMoments(cv2.moments(m.astype(np.uint8), binaryImage=True)).ravel()
        hu = np.sign(hu) * np.log10(np.abs(hu) + 1e-30) / 10
        hull = cv2.convexHull(cv2.findNonZero(m.astype(np.uint8)))
        solidity = m.sum() / max(cv2.contourArea(hull), 1.0)
        scalars = np.array([np.log(frame.elongation), solidity, m.mean()])
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        hist = cv2.calcHist([hsv], [0, 1, 2], m.astype(np.uint8), [12, 4, 4], [0, 180, 0, 256, 0, 256]).ravel()
        colour = np.sqrt(hist / max(hist.sum(), 1))
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
        gx, gy = cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1)
        mag = np.hypot(gx, gy) * cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8))
        theta = np.mod(np.arctan2(gy, gx) - frame.angle, np.pi)
        edges = np.histogram(theta, bins=12, range=(0, np.pi), weights=mag)[0]
        edges = edges + edges[::-1]  # the same under the axis reflection
        blocks = [(shape.ravel(), 1.0), (hu, 0.5), (scalars, 0.5), (colour, 0.6), (edges, 0.4)]
        vec = np.concatenate([w * b / max(np.linalg.norm(b), 1e-12) for b, w in blocks])
        return (vec / np.linalg.norm(vec)).astype(np.float32)

    # ------------------------------------------------------------------ dense correspondence
    def dense_pair(self, source: ImageView, target: ImageView) -> tuple[DenseFeatures, DenseFeatures]:
        return self.dense_pairs([source], target)[0]

    def dense_pairs(
        self, sources: Sequence[ImageView], target: ImageView
    ) -> list[tuple[DenseFeatures, DenseFeatures]]:
        """:meth:`dense_pair` of each source with one target (e.g. the TTA variants of a source).

        The target's preparation (working image, mask, frame, canvas layers) and its features do not depend
        on the source, so they are computed once; the target features of every pair share one cell memo.
        """
        t = _Prepared.of(target)
        t_obj = t.frame.to_object()
        t_describe = self._describer(t.lab, t.mask, t_obj, t.frame.scale)
        pairs = []
        for source in sources:
            s = _Prepared.of(source)
            s_to_t, A, score = self._register(s, t)
            extras = {"registration_score": score, "reflected": bool(np.linalg.det(A[:, :2]) < 0)}
            s_describe = self._describer(s.lab, s.mask, t_obj @ s_to_t, s.frame.scale)
            pairs.append((
                LazyDenseFeatures(s_describe, s.mask.shape[::-1], source.size, extras=extras),
                LazyDenseFeatures(t_describe, t.mask.shape[::-1], target.size, mask=t.full_mask, extras=extras),
            ))
        return pairs

    def _register(self, s: _Prepared, t: _Prepared) -> tuple[np.ndarray, np.ndarray, float]:
        """The best registration of source ``s`` onto target ``t``.

        Returns:
            ``(3, 3)`` source working pixels → target working pixels; the ``(2, 3)`` source-canvas →
            target-canvas map it goes through (canvases covering both objects); its agreement score.
        """
        extent = max(s.extent, t.extent)
        s_canvas, t_canvas = s.canvas(extent), t.canvas(extent)
        hyps = _hypotheses((s.frame.elongation, t.frame.elongation))
        if not self.reflections:
            hyps = [L for L in hyps if np.linalg.det(L) > 0]
        scored = []
        for L in hyps:
            A = _about_centre(L)
            scored.append((_agreement(cv2.warpAffine(s_canvas, A, (CANVAS, CANVAS)), t_canvas), A))
        scored.sort(key=lambda x: -x[0])
        if self.refine:
            # Coarse moment alignment is a few cells off, enough to garble fine texture, so the leading
            # hypotheses are refined before they are compared.
            scored = [_refine(s_canvas, t_canvas, A, score) for score, A in scored[:REFINED_HYPOTHESES]]
            scored.sort(key=lambda x: -x[0])
        best_score, A = scored[0]
        # source working pixels → source canvas → (registration A) → target canvas → target working pixels
        Ms, Mt = (np.vstack([_canvas_map(p.frame, extent), [0, 0, 1]]) for p in (s, t))
        return np.linalg.inv(Mt) @ np.vstack([A, [0, 0, 1]]) @ Ms, A, float(best_score)

    def _describer(
        self, lab: np.ndarray, mask: np.ndarray, to_object: np.ndarray, scale: float
    ) -> Callable[[np.ndarray], np.ndarray]:
        """The feature function of a working image's cells: flat indices ``(k,)`` → ``(k, C)`` float32.

        ``lab`` ``(h, w, 3)`` is the working image in scaled CIE-Lab (:func:`_lab`), ``mask`` ``(h, w)`` its
        object mask; ``to_object`` (3, 3) maps its pixels to the target's object coordinates; ``scale`` is
        its own √area in pixels (distances and densities are measured relative to the object's own size).
        The per-pixel inputs need whole-image filters and are computed here; their random Fourier features,
        the bulk of the cost, are per pixel, so only the cells asked for are evaluated, each once.
        """
        h, w = mask.shape
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        pos = pix @ to_object[:2].T
        m8 = mask.astype(np.uint8)
        inside = cv2.distanceTransform(m8, cv2.DIST_L2, 5)
        outside = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5)
        signed = ((inside - outside) / scale)[..., None]
        sigma = max(DENSITY_RADIUS * scale, 0.5)
        density = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), sigma)[..., None]
        colour = cv2.GaussianBlur(lab, (0, 0), 1.5)
        # (per-pixel inputs (h·w, D) float32, kernel length scale, frequency seed, block weight) in channel order
        blocks = [
            (pos, POSITION_SCALE, self.seed, BLOCK_WEIGHTS["position"]),
            (signed, DISTANCE_SCALE, self.seed + 1, BLOCK_WEIGHTS["distance"]),
            (density, DENSITY_SCALE, self.seed + 2, BLOCK_WEIGHTS["density"]),
            (colour, COLOUR_SCALE, self.seed + 3, BLOCK_WEIGHTS["colour"]),
        ]
        blocks = [(v.reshape(h * w, -1).astype(np.float32), ell, seed, np.float32(wt)) for v, ell, seed, wt in blocks]

        done = np.zeros(h * w, bool)
        rows = np.empty((h * w, 2 * N_FREQUENCIES * len(blocks)), np.float32)

        def describe(index: np.ndarray) -> np.ndarray:
            todo = index[~done[index]]
            if len(todo):
                rows[todo] = np.concatenate([wt * _rff(v[todo], ell, seed) for v, ell, seed, wt in blocks], axis=1)
                done[todo] = True
            return rows[index]

        return describe


def _extent(mask: np.ndarray, frame: ObjectFrame) -> float:
    v, u = np.nonzero(mask)
    obj = np.stack([u, v, np.ones_like(u)], axis=1) @ frame.to_object()[:2].T
    return float(np.abs(obj).max() * 1.1 + 0.05)


def _canvas_layers(lab: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(h, w, 5)`` float32 layers of a working image compared on the canvas: mask, Lab colour × mask,
    gradient magnitude × mask."""
    m = mask.astype(np.float32)
    gray = lab[..., 0]
    grad = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))
    return np.dstack([m, lab * m[..., None], grad * m])


@dataclass
class _Prepared:
    """One view at the working resolution, with what registration needs of it alone.

    Attributes:
        lab: ``(h, w, 3)`` float32 working image in scaled CIE-Lab.
        mask: ``(h, w)`` bool working mask.
        full_mask: ``(H, W)`` bool mask at the view's size (estimated when the view has none).
        frame: the working mask's object frame.
        extent: half-side of the object in its frame (units of √area) the canvas must cover.
        layers: ``(h, w, 5)`` :func:`_canvas_layers`.
    """

    lab: np.ndarray
    mask: np.ndarray
    full_mask: np.ndarray
    frame: ObjectFrame
    extent: float
    layers: np.ndarray

    @classmethod
    def of(cls, view: ImageView) -> _Prepared:
        img, mask, full_mask = _working(view)
        frame = object_frame(mask)
        lab = _lab(img)
        return cls(lab, mask, full_mask, frame, _extent(mask, frame), _canvas_layers(lab, mask))

    def canvas(self, extent: float) -> np.ndarray:
        """``(CANVAS, CANVAS, 5)`` float32 layers on the canvas covering object coordinates [−extent, extent]²."""
        return cv2.warpAffine(self.layers, _canvas_map(self.frame, extent), (CANVAS, CANVAS), flags=cv2.INTER_LINEAR)


def _agreement(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of the canvas masks, plus colour and edge agreement inside their overlap."""
    ma, mb = a[..., 0], b[..., 0]
    inter = np.minimum(ma, mb)
    iou = inter.sum() / max(np.maximum(ma, mb).sum(), 1e-9)
    both = inter > 0.5
    if both.sum() < 8:
        return float(iou)
    colour = np.exp(-np.sum((a[..., 1:4] - b[..., 1:4]) ** 2, axis=-1)[both] / 0.02).mean()
    ga, gb = a[..., 4][both], b[..., 4][both]
    edge = float(np.corrcoef(ga, gb)[0, 1]) if ga.std() > 1e-6 and gb.std() > 1e-6 else 0.0
    return float(iou + REGISTRATION_COLOUR * colour + REGISTRATION_EDGES * max(edge, 0.0))


def _refine(s_canvas: np.ndarray, t_canvas: np.ndarray, A: np.ndarray, score: float) -> tuple[float, np.ndarray]:
    """Affine ECC of the blurred source mask onto the target's; returns ``(agreement, map)``, never worse.

    ``A`` (2, 3) maps source-canvas cells to target-canvas cells; ECC with the source as template finds the
    map W with source(x) ≈ target(W x), which is the same kind of map.
    """
    src = cv2.GaussianBlur(s_canvas[..., 0], (0, 0), 2.0)
    tgt = cv2.GaussianBlur(t_canvas[..., 0], (0, 0), 2.0)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-5)
    try:
        _, warp = cv2.findTransformECC(src, tgt, A.astype(np.float32), cv2.MOTION_AFFINE, criteria, None, 1)
    except cv2.error:
        return score, A
    refined = warp.astype(np.float64)
    new = _agreement(cv2.warpAffine(s_canvas, refined, (CANVAS, CANVAS)), t_canvas)
    return (new, refined) if new >= score else (score, A)
