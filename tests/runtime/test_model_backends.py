"""Model backends on tiny random models: loading the hub layouts, shapes, batching, device, pixel mapping."""

import numpy as np
import pytest
import torch
from tiny_models import tiny_clip, tiny_dinov2, tiny_stable_diffusion

from pipeline.features import ImageView, WeightsNotFoundError, load_embedder, load_matcher
from pipeline.testing.runtime_data import synthetic_object
from pipeline.transfer import transfer_points


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    base = tmp_path_factory.mktemp("weights")
    return {
        "clip": tiny_clip(base / "clip"),
        "clip_vision": tiny_clip(base / "clip_vision", full=False),
        "dinov2": tiny_dinov2(base / "dinov2"),
        "dift": tiny_stable_diffusion(base / "sd21"),
    }


def _images(n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 255, (int(rng.integers(40, 90)), int(rng.integers(40, 90)), 3), dtype=np.uint8)
            for _ in range(n)]


@pytest.mark.parametrize("name", ["clip", "dift", "dinov2"])
def test_missing_weights_say_what_to_download(tmp_path, name):
    model_id = {"clip": "openai/clip-vit-base-patch32", "dift": "stabilityai/stable-diffusion-2-1",
                "dinov2": "facebook/dinov2-base"}[name]
    with pytest.raises(WeightsNotFoundError, match="--weights") as err:
        load_matcher(name, None)
    assert model_id in str(err.value)
    with pytest.raises(WeightsNotFoundError, match="does not exist"):
        load_matcher(name, str(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(WeightsNotFoundError, match="missing"):
        load_matcher(name, str(tmp_path / "empty"))


def test_clip_embedding_matches_get_image_features(weights):
    from transformers import CLIPModel

    be = load_embedder("clip", str(weights["clip"]), batch_size=2)
    imgs = _images(5)
    emb = be.embed(imgs)
    assert emb.shape == (5, 16) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    ref_model = CLIPModel.from_pretrained(weights["clip"]).eval()
    from pipeline.features._torch import resize_shortest_and_centre_crop, to_tensor

    x = to_tensor([resize_shortest_and_centre_crop(i, 64, 64) for i in imgs], be.mean, be.std, "cpu", torch.float32)
    with torch.no_grad():
        ref = ref_model.get_image_features(pixel_values=x)
    ref = getattr(ref, "pooler_output", ref).numpy()
    np.testing.assert_allclose(emb, ref / np.linalg.norm(ref, axis=1, keepdims=True), atol=1e-5)
    big_batch = load_embedder("clip", str(weights["clip"]), batch_size=16).embed(imgs)
    np.testing.assert_allclose(emb, big_batch, atol=1e-5)


def test_clip_vision_only_and_device(weights):
    be = load_embedder("clip", str(weights["clip_vision"]))
    assert be.embed(_images(2)).shape == (2, 32)  # no projection: pooled output
    assert next(be.model.parameters()).device.type == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA"):
            load_embedder("clip", str(weights["clip"]), device="cuda")


def test_dinov2_shapes_and_batching(weights):
    be = load_embedder("dinov2", str(weights["dinov2"]), batch_size=3, dense_size=56)
    emb = be.embed(_images(4))
    assert emb.shape == (4, 32)
    np.testing.assert_allclose(emb[:2], be.embed(_images(4)[:2]), atol=1e-5)
    d = be.dense(ImageView(_images(1)[0]))
    assert d.features.shape == (32, 4, 4)
    with pytest.raises(ValueError, match="multiple"):
        load_matcher("dinov2", str(weights["dinov2"]), dense_size=50)


@pytest.fixture(scope="module")
def dift(weights):
    return load_matcher("dift", str(weights["dift"]), img_size=32, ensemble_size=2)


def test_dift_features(weights, dift):
    be = dift
    img = _images(1)[0]
    later = []
    be.unet.conv_out.register_forward_hook(lambda *a: later.append(1))
    f = be.dense(ImageView(img))
    assert f.features.shape == (32, 16, 16)  # up-block 1 of the tiny UNet: 32 channels, latent resolution
    assert f.image_size == (img.shape[1], img.shape[0])
    assert not later  # the UNet stopped after the requested up-block
    np.testing.assert_array_equal(f.features, be.dense(ImageView(img)).features)  # seeded noise
    prompted = be.dense(ImageView(img, category="mug")).features
    assert not np.allclose(prompted, f.features)
    be.up_ft_index = 0
    try:
        assert be.dense(ImageView(img)).features.shape[:1] == (64,)  # up-block 0: 64 channels
    finally:
        be.up_ft_index = 1
    with pytest.raises(ValueError, match="up_ft_index"):
        load_matcher("dift", str(weights["dift"]), up_ft_index=5)
    with pytest.raises(ValueError, match="timestep"):
        load_matcher("dift", str(weights["dift"]), t=5000)


@pytest.mark.parametrize("name", ["clip", "dinov2", "dift"])
def test_feature_coordinates_map_back_to_pixels(weights, dift, name):
    """Through a real model: a point transfers onto itself, and onto the scaled point in an enlarged copy."""
    import cv2

    options = {"dense_size": 56} if name == "dinov2" else {}
    be = dift if name == "dift" else load_matcher(name, str(weights[name]), **options)
    img, _ = synthetic_object(3, size=64)
    pts = np.array([[10.0, 12.0], [40.0, 30.0], [55.0, 50.0]])
    same = transfer_points(ImageView(img), pts, ImageView(img), be, restrict_to_mask=False)
    np.testing.assert_allclose(same.points, pts, atol=1.0)
    big = cv2.resize(img, (128, 128), interpolation=cv2.INTER_CUBIC)
    scaled = transfer_points(ImageView(img), pts, ImageView(big), be, restrict_to_mask=False)
    np.testing.assert_allclose(scaled.points, (pts + 0.5) * 2 - 0.5, atol=2.0)


def test_partly_loadable_weights_are_refused(tmp_path):
    import json

    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    root = tmp_path / "clip"
    CLIPVisionModelWithProjection(CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                                                   num_attention_heads=2, image_size=32, patch_size=16,
                                                   projection_dim=8)).save_pretrained(root)
    config = json.loads((root / "config.json").read_text())
    config["projection_dim"] = 12  # the checkpoint's projection is 8 wide
    (root / "config.json").write_text(json.dumps(config))
    with pytest.raises(WeightsNotFoundError, match="could not load model weights"):
        load_embedder("clip", str(root))
    from transformers import CLIPVisionModel

    bare = tmp_path / "bare"
    CLIPVisionModel(CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                                     image_size=32, patch_size=16)).save_pretrained(bare)
    config = json.loads((bare / "config.json").read_text())
    config["architectures"] = ["CLIPVisionModelWithProjection"]  # claims a projection the checkpoint lacks
    (bare / "config.json").write_text(json.dumps(config))
    with pytest.raises(WeightsNotFoundError, match="missing or of the wrong shape"):
        load_embedder("clip", str(bare))
