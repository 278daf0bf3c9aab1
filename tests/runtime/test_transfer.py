import numpy as np
import pytest

from pipeline.features import DenseFeatures, ImageView
from pipeline.features.base import LazyDenseFeatures
from pipeline.features.offline import OfflineBackend, estimate_mask
from pipeline.testing.runtime_data import inside_points, sim_view, similarity_pair, synthetic_object
from pipeline.transfer import TTA_VARIANTS, augment, cosine_at, cosine_maps, transfer_points

BACKEND = OfflineBackend()


def _errors(pairs, with_target_mask=True):
    errs = []
    for seed in pairs:
        (s, sm), (t, tm), A = similarity_pair(seed, size=128)
        pts = inside_points(sm, 5, seed)
        truth = pts @ A[:, :2].T + A[:, 2]
        r = transfer_points(ImageView(s, sm), pts, ImageView(t, tm if with_target_mask else None), BACKEND)
        errs.append(np.linalg.norm(r.points - truth, axis=1))
    return np.concatenate(errs)


def test_offline_transfer_under_similarity_transforms():
    """Target = source rotated (any angle), scaled 0.7–1.3×, shifted, on a new background: ~1 px error."""
    err = _errors(range(6))
    assert np.median(err) < 1.2 and err.max() < 3.0, err


def test_offline_transfer_with_an_estimated_target_mask():
    err = _errors(range(8, 11), with_target_mask=False)
    assert np.median(err) < 2.0, err


def test_cross_instance_handle_to_handle_in_the_synthetic_world():
    """Two instances of a category (pipeline.sim), the source point on the handle lands on the other's handle."""
    hits = 0
    for seed, (cat, part) in enumerate([("mug", "handle"), ("hammer", "handle"), ("pan", "handle"),
                                        ("knife", "handle")]):
        rng = np.random.default_rng(seed)
        s_rgb, _, s_m, s_parts = sim_view(cat, seed, rng.uniform(-1.3, -0.2), size=160)
        t_rgb, t_d, t_m, t_parts = sim_view(cat, seed + 100, rng.uniform(-1.3, -0.2), size=160)
        v, u = np.nonzero(s_parts[part])
        i = np.argmin((u - np.median(u)) ** 2 + (v - np.median(v)) ** 2)
        r = transfer_points(ImageView(s_rgb, s_m), np.array([[u[i], v[i]]], float), ImageView(t_rgb, t_m, t_d),
                            BACKEND)
        pu, pv = np.round(r.points[0]).astype(int)
        hits += bool(t_parts[part][pv, pu])
    assert hits >= 3


def test_cosine_maps_equal_upsample_then_normalise():
    import cv2

    rng = np.random.default_rng(0)
    F = rng.normal(size=(700, 5, 7)).astype(np.float32)  # > 512 channels: cv2's limit is handled
    feats = DenseFeatures(F, (23, 17))
    v = rng.normal(size=(3, 700)).astype(np.float32)
    up = np.concatenate([cv2.resize(np.ascontiguousarray(F[i:i + 100].transpose(1, 2, 0)), (23, 17))
                         for i in range(0, 700, 100)], axis=2)
    ref = np.einsum("hwc,nc->nhw", up / np.linalg.norm(up, axis=2, keepdims=True),
                    v / np.linalg.norm(v, axis=1, keepdims=True))
    np.testing.assert_allclose(cosine_maps(v, feats), ref, atol=1e-5)


def test_dense_feature_pixel_mapping():
    F = np.arange(2 * 4 * 6, dtype=np.float32).reshape(2, 4, 6)
    d = DenseFeatures(F, (60, 40))  # 10 px per cell
    np.testing.assert_allclose(d.pixel_of(np.array([[0.0, 0.0], [5.0, 3.0]])), [[4.5, 4.5], [54.5, 34.5]])
    np.testing.assert_allclose(d.cell_of(d.pixel_of(np.array([[2.3, 1.7]]))), [[2.3, 1.7]])
    np.testing.assert_allclose(d.sample(np.array([[54.5, 34.5]]))[0], F[:, 3, 5])
    np.testing.assert_allclose(d.sample(np.array([[9.5, 4.5]]))[0], (F[:, 0, 0] + F[:, 0, 1]) / 2)


@pytest.mark.parametrize("variant", TTA_VARIANTS)
def test_tta_variants_move_points_with_the_image(variant):
    name, flip, k = variant
    img, mask = synthetic_object(1, size=48)
    img = img[:, :40]  # not square
    view = ImageView(img, mask[:, :40])
    pts = np.array([[3.0, 5.0], [30.0, 40.0], [39.0, 0.0]])
    out, moved = augment(view, pts, flip, k)
    for (u, v), (u2, v2) in zip(pts.astype(int), np.round(moved).astype(int), strict=True):
        np.testing.assert_array_equal(out.image[v2, u2], img[v, u])
        assert out.mask[v2, u2] == view.mask[v, u]


def test_restriction_tta_and_errors():
    (s, sm), (t, tm), A = similarity_pair(3, size=80)
    pts = inside_points(sm, 4, 0)
    r = transfer_points(ImageView(s, sm), pts, ImageView(t, tm), BACKEND, tta=True)
    assert r.restricted and tm[np.round(r.points[:, 1]).astype(int), np.round(r.points[:, 0]).astype(int)].all()
    truth = pts @ A[:, :2].T + A[:, 2]
    assert np.linalg.norm(r.points - truth, axis=1).max() < 3.0
    assert r.variant in {v[0] for v in TTA_VARIANTS}
    np.testing.assert_allclose(r.fused("mean"), r.points.mean(0))
    assert r.fused("best").tolist() == r.points[np.argmax(r.confidence)].tolist()
    with pytest.raises(ValueError, match="outside"):
        transfer_points(ImageView(s, sm), np.array([[500.0, 3.0]]), ImageView(t, tm), BACKEND)
    with pytest.raises(ValueError, match="no source"):
        transfer_points(ImageView(s, sm), np.zeros((0, 2)), ImageView(t, tm), BACKEND)


def test_offline_embedding_retrieves_transformed_copies():
    srcs, tgts = [], []
    for seed in range(10):
        (s, sm), (t, tm), _ = similarity_pair(seed, size=96)
        srcs.append((s, sm))
        tgts.append((t, tm))
    E = BACKEND.embed([s for s, _ in srcs], [m for _, m in srcs])
    Q = BACKEND.embed([t for t, _ in tgts], [m for _, m in tgts])
    assert E.shape[0] == 10 and np.allclose(np.linalg.norm(E, axis=1), 1, atol=1e-5)
    assert (np.argmax(Q @ E.T, axis=1) == np.arange(10)).mean() >= 0.9


def test_mask_estimation_from_depth():
    img, mask = synthetic_object(4, size=96)
    vv, uu = np.mgrid[0:96, 0:96]
    depth = (0.8 + 0.002 * vv).astype(np.float32)  # a tilted table
    depth[mask] -= 0.05  # the object stands 5 cm proud of it
    est = estimate_mask(img, depth)
    iou = (est & mask).sum() / (est | mask).sum()
    assert iou > 0.95
    depth[5:20, 5:20] -= 0.05  # a second, smaller object in the corner: the seed picks which one
    assert estimate_mask(img, depth, seed=np.array([10.0, 12.0]))[5:20, 5:20].all()
    assert not estimate_mask(img, depth, seed=np.array([10.0, 12.0]))[mask].any()
    assert (estimate_mask(img, depth) == est).all()  # no seed: the big central one


def test_cosine_at_equals_the_maps_at_those_pixels_and_cosine_maps_resizes():
    import cv2

    rng = np.random.default_rng(1)
    F = rng.normal(size=(40, 6, 9)).astype(np.float32)
    feats = DenseFeatures(F, (31, 20))
    v = rng.normal(size=(2, 40))
    maps = cosine_maps(v, feats)
    pixels = np.array([[0.0, 0.0], [30.0, 19.0], [12.0, 7.0], [5.0, 18.0]])
    np.testing.assert_allclose(cosine_at(v, feats, pixels), maps[:, [0, 19, 7, 18], [0, 30, 12, 5]], atol=1e-6)
    up = cv2.resize(np.ascontiguousarray(F.transpose(1, 2, 0)), (13, 11))  # another output size
    ref = np.einsum("hwc,nc->nhw", up / np.linalg.norm(up, axis=2, keepdims=True),
                    v / np.linalg.norm(v, axis=1, keepdims=True))
    np.testing.assert_allclose(cosine_maps(v, feats, (13, 11)), ref, atol=1e-5)


def test_lazy_features_equal_the_whole_map_and_describe_each_cell_once():
    rng = np.random.default_rng(2)
    F = rng.normal(size=(8, 5, 7)).astype(np.float32)
    asked = []

    def describe(index):
        asked.extend(index.tolist())
        return F.reshape(8, -1)[:, index].T

    lazy = LazyDenseFeatures(describe, (7, 5), (21, 15))
    eager = DenseFeatures(F, (21, 15))
    pixels = rng.uniform(-0.5, 20.5, size=(30, 2)) * [1, 14 / 20]
    np.testing.assert_array_equal(lazy.sample(pixels), eager.sample(pixels))
    assert len(asked) == len(set(asked)) < 35
    np.testing.assert_array_equal(lazy.features, F)


def test_offline_dense_pairs_equal_dense_pair_per_source():
    (s, sm), (t, tm), _ = similarity_pair(5, size=80)
    sources = [augment(ImageView(s, sm), np.zeros((1, 2)), flip, k)[0] for _, flip, k in TTA_VARIANTS[::3]]
    pairs = BACKEND.dense_pairs(sources, ImageView(t, tm))
    for source, (src_f, tgt_f) in zip(sources, pairs, strict=True):
        one_s, one_t = BACKEND.dense_pair(source, ImageView(t, tm))
        np.testing.assert_array_equal(src_f.features, one_s.features)
        np.testing.assert_array_equal(tgt_f.features, one_t.features)
        assert src_f.extras == one_s.extras == tgt_f.extras
