"""A rerun recording of one ``membank grasp`` run, one step of the ``stage`` timeline per stage.

Entity tree (the 3D scene is the camera frame, OpenCV axes)::

    scene/camera                  pinhole of the observation
    scene/camera/image            colour, with the pointing/grasp hands, u*, the ROI box, transferred points
    scene/camera/depth            depth (metres)
    scene/points                  the observation's point cloud (subsampled)
    scene/pointing/{hand,ray,target}
    scene/gesture/hand
    scene/grasp/{R_h,candidates,chosen}
    roi/image                     the target crop I^T with the transferred contact points
    retrieval/{rank}/image        retrieved source crops I^S with their contact points C^S
    summary                       scores, timings, backend (markdown)
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from membank import hand as hand_joints
from membank import rerun_cli, viz
from membank.camera import depth_to_points
from pipeline.grasp import Grasp
from pipeline.observation import HandPose, Observation
from pipeline.pointing import PointingResult, crop_with_padding

STAGE_TIMELINE = "stage"
STAGES = ("observation", "pointing", "retrieval", "transfer", "rotation", "candidates", "grasp")
MAX_CLOUD_POINTS = 60_000
POINTING_COLOUR = (255, 120, 180)
GESTURE_COLOUR = (70, 120, 255)
CHOSEN_COLOUR = (40, 230, 60)
SHOWN_RETRIEVALS = 5  # retrieved crops the default layout has a view for (the runtime's default top-K)


@dataclass
class RetrievedView:
    """One retrieved memory entry as shown: its crop ``(h, w, 3)`` uint8, contact points ``(n, 2)`` crop px."""

    triplet_id: str
    score: float
    image: np.ndarray | None = None
    contact_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    label: str = ""


def gripper_strips(grasp: Grasp) -> list[np.ndarray]:
    """Line strips of a parallel-jaw gripper at ``grasp``: the two fingers, the palm bar and the stem, ``(k, 3)``."""
    x, y = grasp.approach, grasp.closing
    half = grasp.width / 2
    tip, base = grasp.t + grasp.depth * x, grasp.t - 0.02 * x
    left, right = y * half, -y * half
    return [
        np.array([tip + left, base + left, base + right, tip + right]),
        np.array([base, base - 0.04 * x]),
    ]


def grasp_blueprint(extra_images: Sequence[tuple[str, str]] = ()) -> rrb.Blueprint:
    """The default layout: the camera image with every 2D overlay and the 3D scene, then the ROI, the
    retrieved crops and the summary; ``extra_images`` (origin, title) add 2D views in the bottom row."""
    retrieved = [rrb.Spatial2DView(origin=f"retrieval/{rank}", name=f"retrieved #{rank + 1}")
                 for rank in range(SHOWN_RETRIEVALS)]
    bottom = [rrb.Spatial2DView(origin="roi", name="target crop I^T"), rrb.Grid(*retrieved, name="retrieved I^S"),
              *(rrb.Spatial2DView(origin=origin, name=title) for origin, title in extra_images),
              rrb.TextDocumentView(origin="summary", name="summary")]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(rrb.Spatial2DView(origin="scene/camera", name="camera"),
                           rrb.Spatial3DView(origin="scene", name="scene (camera frame, m)")),
            rrb.Horizontal(*bottom),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class GraspRecorder:
    """Sends the stages of one grasp decision to rerun as they are logged: to an ``.rrd`` file at ``sink``, or
    where rerun's script flags say (``sink`` from :func:`membank.rerun_cli.rerun_options`)."""

    def __init__(self, sink: str | Path | argparse.Namespace, application_id: str = "membank_grasp",
                 blueprint: rrb.Blueprint | None = None) -> None:
        self.args = sink if isinstance(sink, argparse.Namespace) else rerun_cli.save_to(sink)
        self.rec = rerun_cli.start(self.args, application_id, blueprint or grasp_blueprint())
        viz.log_annotations(self.rec, "scene/pointing")
        viz.log_annotations(self.rec, "scene/gesture")
        self.rec.log("scene", rr.ViewCoordinates.RDF, static=True)

    def _stage(self, name: str) -> None:
        self.rec.set_time(STAGE_TIMELINE, sequence=STAGES.index(name))

    def observation(self, obs: Observation) -> None:
        self._stage("observation")
        K = obs.intrinsics
        self.rec.log("scene/camera", rr.Pinhole(image_from_camera=K.matrix, width=K.width, height=K.height,
                                                camera_xyz=rr.ViewCoordinates.RDF), static=True)
        self.rec.log("scene/camera/image", rr.Image(obs.color))
        self.rec.log("scene/camera/depth", rr.DepthImage(obs.depth, meter=1.0))
        valid = np.isfinite(obs.depth) & (obs.depth > 0)
        points = depth_to_points(obs.depth, K, organised=False)
        colours = obs.color[valid]
        step = max(1, len(points) // MAX_CLOUD_POINTS)
        self.rec.log("scene/points", rr.Points3D(points[::step], colors=colours[::step], radii=0.0015))

    def hand(self, role: str, hand: HandPose, colour: tuple[int, int, int]) -> None:
        """A pointing (``role='pointing'``) or grasp (``'gesture'``) hand in 3D and on the image."""
        viz.log_skeleton(self.rec, f"scene/{role}/hand", hand.keypoints_3d, radius=0.004)
        self.rec.log(
            f"scene/camera/image/{role}_hand",
            rr.Points2D(hand.keypoints_2d, colors=colour, radii=2.0),
            rr.LineStrips2D(viz.skeleton_strips(hand.keypoints_2d), colors=colour),
        )

    def pointing(self, hand: HandPose | None, result: PointingResult, obs: Observation) -> None:
        self._stage("pointing")
        if hand is not None:
            self.hand("pointing", hand, POINTING_COLOUR)
        self.rec.log("scene/pointing/ray", rr.LineStrips3D([np.stack([result.origin, result.point])],
                                                           colors=POINTING_COLOUR, radii=0.002))
        self.rec.log("scene/pointing/target", rr.Points3D([result.point], colors=POINTING_COLOUR, radii=0.008))
        x0, y0, x1, y1 = result.roi_box
        self.rec.log("scene/camera/image/roi", rr.Boxes2D(array=[x0, y0, x1, y1], array_format=rr.Box2DFormat.XYXY,
                                                          labels="ROI", colors=POINTING_COLOUR))
        self.rec.log("scene/camera/image/target", rr.Points2D([result.pixel], colors=POINTING_COLOUR, radii=5.0))
        self.rec.log("roi/image", rr.Image(crop_with_padding(obs.color, result.roi_box)))

    def retrieval(self, retrieved: Sequence[RetrievedView]) -> None:
        self._stage("retrieval")
        for rank, item in enumerate(retrieved):
            base = f"retrieval/{rank}"
            if item.image is not None:
                self.rec.log(f"{base}/image", rr.Image(item.image))
                if len(item.contact_points):
                    self.rec.log(f"{base}/image/contacts",
                                 rr.Points2D(item.contact_points, colors=viz.CONTACT_COLOUR, radii=3.0))
            self.rec.log(f"{base}/info", rr.TextDocument(
                f"**{rank + 1}.** `{item.triplet_id}` score {item.score:.3f} {item.label}",
                media_type=rr.MediaType.MARKDOWN))

    def transfer(self, points_px: np.ndarray, roi_box: tuple[int, int, int, int] | None,
                 contact_point: np.ndarray | None) -> None:
        """Transferred contact points ``(n, 2)`` full-image px, and their 3D point ``(3,)`` if any."""
        self._stage("transfer")
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        self.rec.log("scene/camera/image/transferred", rr.Points2D(pts, colors=viz.CONTACT_COLOUR, radii=4.0))
        if roi_box is not None:
            self.rec.log("roi/image/transferred",
                         rr.Points2D(pts - np.array(roi_box[:2]), colors=viz.CONTACT_COLOUR, radii=3.0))
        if contact_point is not None:
            self.rec.log("scene/grasp/contact", rr.Points3D([contact_point], colors=viz.CONTACT_COLOUR, radii=0.006))

    def rotation(self, hand: HandPose | None, R_h: np.ndarray | None, at: np.ndarray | None) -> None:
        self._stage("rotation")
        if hand is not None:
            self.hand("gesture", hand, GESTURE_COLOUR)
        if R_h is not None:
            origin = at if at is not None else hand.keypoints_3d[hand_joints.INDEX_MCP] if hand is not None else None
            if origin is not None:
                self.rec.log("scene/grasp/R_h", rr.Arrows3D(
                    origins=np.repeat(np.asarray(origin, float)[None], 3, axis=0), vectors=0.06 * np.asarray(R_h).T,
                    colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)], labels=["approach", "closing", "normal"]))

    def candidates(self, grasps: Sequence[Grasp]) -> None:
        self._stage("candidates")
        if not grasps:
            return
        scores = np.array([g.score for g in grasps], dtype=np.float64)
        span = np.ptp(scores) or 1.0
        shade = ((scores - scores.min()) / span * 200 + 55).astype(np.uint8)
        strips, colours = [], []
        for g, s in zip(grasps, shade, strict=True):
            for strip in gripper_strips(g):
                strips.append(strip)
                colours.append((s, s // 2, 255 - s))
        self.rec.log("scene/grasp/candidates", rr.LineStrips3D(strips, colors=colours, radii=0.001))

    def chosen(self, grasp: Grasp | None, summary_markdown: str) -> None:
        self._stage("grasp")
        if grasp is not None:
            self.rec.log("scene/grasp/chosen",
                         rr.LineStrips3D(gripper_strips(grasp), colors=CHOSEN_COLOUR, radii=0.003))
        self.rec.log("summary", rr.TextDocument(summary_markdown, media_type=rr.MediaType.MARKDOWN))

    def close(self) -> Path | None:
        """Finish the recording; the ``.rrd`` file it was saved to, if any."""
        rerun_cli.finish(self.rec, self.args)
        return None if self.args.save is None else Path(self.args.save)
