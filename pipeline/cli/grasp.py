"""``membank grasp`` (GAT-Grasp on one RGB-D capture) and ``membank calibrate hand-eye``.

Heavy imports (cv2, the detectors, the runtime) happen inside the commands so ``membank --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import typer

from membank import rerun_cli
from pipeline.cli.options import TRANSFER_RADIUS_HELP, transfer_radius_overrides

calibrate_app = typer.Typer(
    name="calibrate",
    help="Calibrate the camera against the robot.",
    no_args_is_help=True,
    add_completion=False,
)


def register(app: typer.Typer) -> None:
    """Add ``grasp`` and ``calibrate hand-eye`` to ``app``."""
    app.command("grasp", no_args_is_help=True)(grasp)
    app.add_typer(calibrate_app, name="calibrate")


@rerun_cli.rerun_options
def grasp(
    bank: Path = typer.Option(..., "--bank", help="Affordance memory bank (a folder made by `membank ingest`)."),
    color: Path = typer.Option(..., "--color", help="Scene colour image (.png/.jpg), the object in view."),
    depth: Path = typer.Option(..., "--depth", help="Scene depth: 16-bit .png in sensor units, or .npy in metres."),
    intrinsics: Path = typer.Option(
        ..., "--intrinsics",
        help="Camera intrinsics: .json with fx, fy, cx, cy, or 3×3 .npy.",
    ),
    pointing: Path = typer.Option(
        ..., "--pointing",
        help="Pointing gesture: a keypoints .json, or an image to run the detector on.",
    ),
    gesture: Path = typer.Option(
        ..., "--gesture",
        help="Grasp gesture: a keypoints .json, or an image to run the detector on.",
    ),
    pointing_depth: Path | None = typer.Option(
        None,
        help="Depth captured with the pointing image or file (default: the scene depth, right when the hand "
        "is in the scene capture).",
    ),
    gesture_depth: Path | None = typer.Option(
        None,
        help="Depth captured with the gesture image or file (default: the scene depth).",
    ),
    depth_scale: float | None = typer.Option(
        None,
        help="Depth sensor units per metre (default 1000 for 16-bit PNG, 1 for float .npy).",
    ),
    T_base_cam: Path | None = typer.Option(
        None, "--T-base-cam",
        help="Camera pose from `membank calibrate hand-eye` (adds base-frame poses).",
    ),
    detector: str = typer.Option("mediapipe", help="Hand detector for gesture images."),
    hand_side: str | None = typer.Option(
        None,
        help="Use only hands of this side ('right' | 'left'); default: the best-scored.",
    ),
    backend: str | None = typer.Option(
        None,
        help="Feature backend for retrieval and transfer: offline (default, weight-free), clip, dift, dinov2.",
    ),
    candidates: bool | None = typer.Option(
        None, "--candidates/--direct",
        help="Choose among generated grasp candidates (default), or pose the grasp directly from C^T and R_h.",
    ),
    top_k: int | None = typer.Option(None, help="Gesture retrieval top-K (default 5)."),
    retrieval: str | None = typer.Option(
        None,
        help="'gesture' (default: hierarchical, the paper), 'image' (Robo-ABC style) or 'category' "
        "(RAM style, needs --category).",
    ),
    category: str | None = typer.Option(None, help="Target category for --retrieval category."),
    where: str | None = typer.Option(None, help="SQL predicate on the bank view, e.g. \"source = 'hoi4d'\"."),
    weights: list[str] | None = typer.Option(
        None,
        help="Local model weights as BACKEND=DIR (repeatable), e.g. clip=/models/clip; nothing is downloaded.",
    ),
    device: str | None = typer.Option(None, help="Torch device for model backends (default cpu)."),
    roi_size: int | None = typer.Option(
        None,
        help="Side of the target ROI in pixels (default: 0.3 m at the target's depth).",
    ),
    epsilon: float = typer.Option(0.01, help="ε: depth points within this many metres of the pointing ray are hits."),
    finger_axis: bool = typer.Option(
        True, help="Fit the pointing finger's axis to its depth pixels and aim along it (off: the index "
        "keypoints' own line, e.g. for exact keypoints from motion capture).",
    ),
    transfer_radius: str | None = typer.Option(None, "--transfer-radius", help=TRANSFER_RADIUS_HELP),
    out: Path = typer.Option(Path("grasp.json"), "--out", help="Where to write the result."),
    rrd: Path | None = typer.Option(None, "--rrd", help=rerun_cli.RRD_HELP),
    rerun_args: argparse.Namespace | None = None,
) -> None:
    """Run GAT-Grasp on one RGB-D capture: pointing → ROI → retrieval → transfer → R_h → grasp.

    Writes OUT (JSON): the chosen grasp in the camera frame (GraspNet convention: t, R with columns
    approach/closing/normal, width, depth; plus the 17-float graspnetAPI row and a tool-frame pose with
    z = approach at the fingertip centre; base-frame poses too with --T-base-cam), the pointing result,
    the retrieved triplets, the transferred contact points and per-stage timings.

    A rerun recording of every stage goes where rerun's standard flags say (--save FILE or --rrd FILE,
    --spawn, --serve, --connect [--url URL], --stdout); without them, none is made.
    """
    from pipeline.grasp_run import GraspRunOptions, run_grasp

    sink = rerun_cli.with_rrd(rerun_args, rrd)
    pairs = []
    for item in weights or []:
        name, sep, folder = item.partition("=")
        if not sep or not name or not folder:
            typer.echo(f"error: --weights takes BACKEND=DIR, got {item!r}", err=True)
            raise typer.Exit(code=2)
        pairs.append((name, folder))
    options = GraspRunOptions(
        bank=bank, color=color, depth=depth, intrinsics=intrinsics, pointing=pointing, gesture=gesture,
        pointing_depth=pointing_depth, gesture_depth=gesture_depth, depth_scale=depth_scale, T_base_cam=T_base_cam,
        detector=detector, hand_side=hand_side, backend=backend, candidates=candidates, top_k=top_k,
        retrieval=retrieval, category=category, where=where, weights=pairs, device=device,
        roi_size=roi_size, epsilon=epsilon, finger_axis=finger_axis, out=out, rerun=sink,
        decide_overrides=transfer_radius_overrides(transfer_radius),
    )
    try:
        summary = run_grasp(options)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(code=2) from None
    typer.echo(summary, err=sink is not None and sink.stdout)  # stdout carries the recording then


@calibrate_app.command("hand-eye", no_args_is_help=True)
def hand_eye(
    poses: Path = typer.Option(..., "--poses", help="JSON list of {flange, target | image} pairs (see below)."),
    out: Path = typer.Option(Path("T_base_cam.json"), "--out", help="Where to write the calibration."),
    intrinsics: Path | None = typer.Option(None, help="Camera intrinsics, needed when poses give images."),
    board: str | None = typer.Option(None, help="Chessboard inner corners COLSxROWS (e.g. 8x5) for images."),
    square: float | None = typer.Option(None, help="Chessboard square side in metres, for images."),
    method: str = typer.Option(
        "tsai",
        help="cv2 method of the linear solution: tsai, park, horaud, andreff, daniilidis.",
    ),
    refine: bool = typer.Option(True, help="Refine the linear solution by least squares over both unknowns."),
) -> None:
    """Calibrate a static camera to the robot base (eye-to-hand) from flange poses and target detections.

    POSES is a JSON list (or {"poses": [...]}) with one entry per arm pose.

    "flange": T_base_flange as a 4×4, or xCore's \\[x, y, z, rx, ry, rz] (metres, radians, R = Rz·Ry·Rx).

    "target": T_cam_target as a 4×4 from your own detector, or "image": a photo of the chessboard fixed to
    the flange (path relative to POSES; needs --intrinsics, --board and --square).

    Images without a detectable board are skipped and reported. Writes {"T_base_cam": 4×4, residuals, …},
    which `membank grasp --T-base-cam` and the robot side read. Use 15–30 poses tilted about different axes.
    """
    from pipeline.hand_eye import calibrate_eye_to_hand, read_pose_pairs, save_calibration

    try:
        pairs = read_pose_pairs(poses, intrinsics, board, square)
        for name, why in pairs.skipped:
            typer.echo(f"skipped {name}: {why}", err=True)
        result = calibrate_eye_to_hand(pairs.T_base_flange, pairs.T_cam_target, method=method, refine=refine)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(code=2) from None
    save_calibration(out, result)
    typer.echo(
        f"T_base_cam from {result.num_poses} poses ({method}{', refined' if refine else ''}): residual "
        f"{result.residual_translation_mm:.2f} mm / {result.residual_rotation_deg:.3f}° RMS → {out}"
    )
    spread = max(v["translation_mm"] for v in result.method_spread.values())
    typer.echo(f"cv2 methods agree within {spread:.2f} mm of the result")
