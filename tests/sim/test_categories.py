"""One clip per category, small: the grasp touches its part, the masks show hand and part, and the contact
frame goes to an artifact folder to look at ($MEMBANK_TEST_ARTIFACTS, else the test's tmp dir)."""

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from membank.ingest.hoi4d.palette import colorize
from pipeline.sim import catalog
from pipeline.sim.clips import plan_clips, render_clip
from pipeline.sim.hand_model import GRASP_TYPES


@pytest.mark.parametrize("name", list(catalog.categories()))
def test_every_category_renders_a_grasp(name, tmp_path):
    spec = plan_clips(1, 21, [name], size=(256, 144), frames=14)[0]
    clip = render_clip(spec)
    truth = clip.truth
    t = truth["contact_frame"]
    assert truth["grasp_type"] in GRASP_TYPES and truth["grasped_part"] in truth["parts"]
    assert len(truth["contact_points_3d"]) == len(truth["contact_visible"]) > 0
    part_index = truth["palette"][truth["grasped_part"]]
    assert (clip.masks[t] == truth["hand_palette_index"]).sum() > 20
    assert (clip.masks[t] == part_index).sum() > 0
    # The part-label image (object at rest, no hand) has every visible part, and only object pixels.
    labels = clip.part_labels
    assert set(np.unique(labels)) - {0} <= set(truth["parts"].values())
    assert (labels == truth["parts"][truth["grasped_part"]]).any()
    # True contacts project onto or next to the grasped part as seen at rest (±3 px).
    grown = cv2.dilate((labels == truth["parts"][truth["grasped_part"]]).astype(np.uint8), np.ones((7, 7), np.uint8))
    uv = np.rint(np.asarray(truth["contact_points_2d"])).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < 256) & (uv[:, 1] >= 0) & (uv[:, 1] < 144)
    assert grown[uv[ok, 1], uv[ok, 0]].mean() > 0.9
    out = Path(os.environ.get("MEMBANK_TEST_ARTIFACTS", tmp_path)) / "sim_categories"
    out.mkdir(parents=True, exist_ok=True)
    picture = np.concatenate([clip.frames[t], colorize(clip.masks[t])], axis=1)
    assert cv2.imwrite(str(out / f"{name}.png"), picture[..., ::-1])
