"""``membank ingest hoi4d``, ``membank ingest captures`` and ``membank capture-template``.

Heavy imports (pyarrow, av, cv2) happen inside the commands so ``membank --help`` stays fast.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import typer

ingest_app = typer.Typer(
    help="Mine hand–object interaction datasets into a bank of affordance triplets.",
    no_args_is_help=True,
)


def register(app: typer.Typer) -> None:
    """Add ``ingest`` and ``capture-template`` to the ``membank`` app."""
    app.add_typer(ingest_app, name="ingest")
    app.command("capture-template")(capture_template)


def _run_location(out: str, run_id: str, resume: bool):
    """``(bank location, run location)`` of ``--out``; without ``--resume`` the run's state is cleared first.
    A bad ``--out`` exits with code 2."""
    from membank import storage
    from membank.ingest import jobs

    try:
        bank_loc = storage.resolve(out)
    except ValueError as exc:
        typer.echo(f"error: --out: {exc}", err=True)
        raise typer.Exit(2) from None
    run_loc = bank_loc / "runs" / run_id
    if not resume:
        for name in (jobs.DONE_FILE, jobs.FAILURES_FILE, jobs.WARNINGS_FILE):
            (run_loc / name).delete()
    return bank_loc, run_loc


@ingest_app.command("hoi4d")
def ingest_hoi4d(
    root: str = typer.Argument(..., help="HOI4D dataset folder or URI (file://…, s3://…; the *-root options too): "
                                         "clips under it (merged layout) and/or the archive folders "
                                         "HOI4D_release/, HOI4D_depth_video/, HOI4D_annotations/, handpose/ or "
                                         "Hand_pose/, camera_params/. Remote clips are fetched one at a time."),
    out: str = typer.Option(..., "--out", "-o", help="Bank folder or URI (file://…, s3://…; created when missing, "
                                                     "appended to otherwise)."),
    clips: Path | None = typer.Option(None, "--clips", help="Clip list (release.txt style, CRLF ok); default: "
                                                            "every clip folder found under the roots."),
    categories: list[str] | None = typer.Option(None, "--categories", "-c",
                                                help="Only these categories (names like Mug or ids like C2; "
                                                     "repeat or comma-separate)."),
    limit: int | None = typer.Option(None, "--limit", help="Process at most this many clips (after filtering)."),
    workers: int | None = typer.Option(None, "--workers", "-j", help="Clips processed at once. local: worker "
                                                                     "processes (1 = in-process; default: the cores "
                                                                     "here); ray: tasks in flight (default: the "
                                                                     "cluster's CPUs)."),
    engine: str = typer.Option("local", "--engine", help="local: processes on this machine; ray: Ray tasks on a "
                                                         "cluster (--address). Same bank, failures and resume."),
    address: str | None = typer.Option(None, "--address", help="--engine ray: an existing cluster ('auto', "
                                                               "'ray://head:10001', 'host:6379'); default: start a "
                                                               "local one for this job."),
    retries: int = typer.Option(3, "--retries", help="Reruns of a clip whose worker process died; then it is "
                                                     "a failure record (stage 'worker') that a resume retries."),
    run_id: str | None = typer.Option(None, "--run-id", help="Run name under BANK/runs/. Default: derived from the "
                                                             "root and the selection, so the same command resumes."),
    resume: bool = typer.Option(True, "--resume/--no-resume", help="Skip clips this run already finished "
                                                                   "(default). --no-resume redoes every clip; "
                                                                   "triplets already in the bank are never "
                                                                   "duplicated."),
    rgb_root: str | None = typer.Option(None, "--rgb-root", help="Separate root of align_rgb/ (split download)."),
    depth_root: str | None = typer.Option(None, "--depth-root", help="Separate root of align_depth/."),
    annotation_root: str | None = typer.Option(None, "--annotation-root",
                                               help="Separate root of 2Dseg/, 3Dseg/, objpose/, action/."),
    hand_root: str | None = typer.Option(None, "--hand-root",
                                         help="Folder holding handpose/refinehandpose_* or Hand_pose/handpose_*."),
    camera_root: str | None = typer.Option(None, "--camera-root", help="Folder holding camera_params/."),
    mano: Path | None = typer.Option(None, "--mano", help="Folder with your MANO_RIGHT/MANO_LEFT model files: 3-D "
                                                          "joints by MANO forward kinematics instead of lifting "
                                                          "kps2D with depth (optional; never shipped)."),
    crop_size: int = typer.Option(256, "--crop-size", help="Side of the stored square crop in px (0 = native)."),
    contact_points: int = typer.Option(5, "--contact-points", help="Contact points per triplet (about 5)."),
    source_surface: bool = typer.Option(True, "--source-surface/--no-source-surface",
                                        help="Mine contact points on the unoccluded object in the source frame, "
                                             "near the hand carried there (decodes its depth too); "
                                             "--no-source-surface keeps the contact frame's points, carried "
                                             "and snapped."),
    shift_raw_masks: bool = typer.Option(True, "--shift-raw-masks/--no-shift-raw-masks",
                                         help="Move raw 2Dseg/mask of cameras 2-4 onto the RGB grid (official "
                                              "offsets); shift_mask folders are used as they are."),
    source: str = typer.Option("hoi4d", "--source", help="Value of the triplets' source column."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
    flush_rows: int = typer.Option(256, "--flush-rows", help="Triplets per bank shard (a shard is written, "
                                                             "atomically, once this many are buffered)."),
) -> None:
    """Mine HOI4D clips (real layout) into the bank: contact frame, contact points, unoccluded object crop,
    21 hand joints and the canonical gesture per hand and interaction.

    Parallel over clips and resumable: re-run the same command after a crash or Ctrl-C. Each bad clip gets a
    failure record in BANK/runs/<run-id>/failures.jsonl and the exit code is 1 when any clip failed.
    """
    from membank import storage
    from membank.ingest import clip_task, engines, jobs
    from membank.ingest.contact import MiningOptions
    from membank.ingest.remote import discover_roots

    if engine not in engines.ENGINES:
        typer.echo(f"error: --engine must be one of {', '.join(engines.ENGINES)}, not {engine!r}", err=True)
        raise typer.Exit(2)
    if engine != "ray" and address is not None:
        typer.echo("error: --address needs --engine ray", err=True)
        raise typer.Exit(2)
    cats = [c for item in (categories or []) for c in item.split(",") if c.strip()]
    try:
        root_loc = storage.resolve(root)
        roots = discover_roots(root_loc, rgb=rgb_root, depth=depth_root, annotations=annotation_root,
                               hands=hand_root, camera_params=camera_root)
        selected = jobs.select_clips(roots, clips, cats, limit)
    except (FileNotFoundError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if mano is not None and not mano.is_dir():
        typer.echo(f"error: --mano {mano} is not a folder", err=True)
        raise typer.Exit(2)
    if crop_size < 0 or contact_points < 1 or flush_rows < 1:
        typer.echo("error: --crop-size must be >= 0, --contact-points and --flush-rows >= 1", err=True)
        raise typer.Exit(2)
    if not selected:
        typer.echo(f"error: no clips to process under {roots.describe()}", err=True)
        raise typer.Exit(2)
    if run_id is None:
        root_key = str(root_loc.local_path().resolve()) if root_loc.is_local else str(root_loc)
        key = "\x1f".join([root_key, str(clips.resolve() if clips else ""), ",".join(sorted(cats)),
                           str(limit)])
        run_id = f"hoi4d-{hashlib.sha1(key.encode()).hexdigest()[:10]}"
    options = clip_task.IngestOptions(
        run_id=run_id,
        mining=MiningOptions(crop_size=crop_size, num_contact_points=contact_points, mano_dir=mano,
                             source_surface=source_surface),
        shift_raw_masks=shift_raw_masks,
    )
    bank_loc, run_loc = _run_location(out, run_id, resume)
    if workers is None:
        workers = 0 if engine == "ray" else os.cpu_count() or 1
    try:
        job_engine = engines.make_engine(workers, engine=engine, address=address, retries=retries)
    except (ImportError, ConnectionError, ValueError, RuntimeError) as exc:
        typer.echo(f"error: --engine {engine}: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"ingesting {len(selected)} clips into {bank_loc} (run {run_id}, {engine} engine, "
               f"{getattr(job_engine, 'workers', 1)} workers)", err=True)
    try:
        summary = jobs.run_ingest(bank_loc, roots, selected, options, engine=job_engine, source=source,
                                  progress=progress, flush_rows=flush_rows,
                                  config={"command": "ingest hoi4d", "root": str(root), "engine": engine})
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(summary.line())
    if summary.clips_failed:
        typer.echo(f"failures: {run_loc / jobs.FAILURES_FILE}", err=True)
    if summary.warnings:
        typer.echo(f"warnings (skipped frames, windows without contact): {run_loc / jobs.WARNINGS_FILE}", err=True)
    if summary.interrupted:
        raise typer.Exit(130)
    if summary.clips_failed:
        raise typer.Exit(1)


@ingest_app.command("captures")
def ingest_captures(
    root: Path = typer.Argument(..., help="Folder of capture folders (any depth; a folder holding object.png, "
                                          "grasp.png, their depth, meta.json or keypoints.json is a capture). "
                                          "Layout: `membank capture-template --help`, docs/captures.md."),
    out: str = typer.Option(..., "--out", "-o", help="Bank folder or URI (created when missing, appended to "
                                                     "otherwise)."),
    hands: str = typer.Option("mediapipe", "--hands", help="Hand backend for captures without keypoints.json: "
                                                           "an installed one (entry-point group "
                                                           "membank.hand_backends; the runtime's: mediapipe), or "
                                                           "keypoints-file (keypoints.json required)."),
    workers: int | None = typer.Option(None, "--workers", "-j", help="Worker processes (1 = in-process; default: "
                                                                     "the cores here)."),
    run_id: str | None = typer.Option(None, "--run-id", help="Run name under BANK/runs/. Default: derived from "
                                                             "ROOT, so the same command resumes."),
    resume: bool = typer.Option(True, "--resume/--no-resume", help="Skip captures this run already finished "
                                                                   "(default); triplets already in the bank are "
                                                                   "never duplicated."),
    crop_size: int = typer.Option(256, "--crop-size", help="Side of the stored square crop in px (0 = native)."),
    contact_points: int = typer.Option(5, "--contact-points", help="Contact points per triplet (about 5)."),
    hand_depth_margin: float = typer.Option(0.008, "--hand-depth-margin",
                                            help="Metres nearer in grasp depth than in object depth that make a "
                                                 "pixel the hand's (above the depth noise)."),
    object_extent: float = typer.Option(0.4, "--object-extent", help="Metres: side of the window the object is "
                                                                     "segmented in when a capture has no "
                                                                     "object_mask.png (larger than the object)."),
    source: str = typer.Option("capture", "--source", help="Value of the triplets' source column."),
    retries: int = typer.Option(3, "--retries", help="Reruns of a capture whose worker process died."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
) -> None:
    """Mine your own RGB-D captures into the bank: one triplet (source 'capture') per capture folder.

    A capture is the object alone, then your hand grasping it, from one still RGB-D camera.

    Mined as HOI4D clips are: joints lifted with depth, canonical gesture, contacts on the unoccluded object.

    Parallel and resumable like `ingest hoi4d`: re-run the same command after a crash or Ctrl-C.

    Bad captures (no hand, hand not touching, depth missing or 8-bit, mismatched sizes, ...) exit with code 1.

    Each gets a failure record naming the file and the problem in BANK/runs/<run-id>/failures.jsonl.
    """
    from membank.ingest import captures, engines, jobs

    try:
        specs = captures.find_captures(root)
    except FileNotFoundError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if not specs:
        typer.echo(f"error: no capture folders under {root} (see `membank capture-template --help`)", err=True)
        raise typer.Exit(2)
    if hands != captures.KEYPOINTS_FILE_BACKEND:
        from membank.hand_backends import hand_backend_names

        if hands not in hand_backend_names():
            installed = ", ".join([*hand_backend_names(), captures.KEYPOINTS_FILE_BACKEND])
            typer.echo(f"error: --hands {hands!r} is not installed; choose one of {installed}", err=True)
            raise typer.Exit(2)
    if crop_size < 0 or contact_points < 1 or hand_depth_margin <= 0 or object_extent <= 0:
        typer.echo("error: --crop-size must be >= 0, --contact-points >= 1, --hand-depth-margin and "
                   "--object-extent > 0", err=True)
        raise typer.Exit(2)
    if run_id is None:
        run_id = f"captures-{hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:10]}"
    options = captures.CaptureOptions(
        run_id=run_id,
        mining=captures.MiningOptions(crop_size=crop_size, num_contact_points=contact_points),
        hands=hands, hand_depth_margin=hand_depth_margin, object_extent=object_extent, source=source,
    )
    bank_loc, run_loc = _run_location(out, run_id, resume)
    engine = engines.make_engine(workers if workers is not None else os.cpu_count() or 1, retries=retries)
    typer.echo(f"ingesting {len(specs)} captures into {bank_loc} (run {run_id}, "
               f"{getattr(engine, 'workers', 1)} workers)", err=True)
    summary = captures.run_captures(bank_loc, specs, options, engine=engine, progress=progress,
                                    config={"command": "ingest captures", "root": str(root)})
    typer.echo(summary.line())
    if summary.clips_failed:
        typer.echo(f"failures: {run_loc / jobs.FAILURES_FILE}", err=True)
    if summary.interrupted:
        raise typer.Exit(130)
    if summary.clips_failed:
        raise typer.Exit(1)


def capture_template(
    folder: Path = typer.Argument(..., help="Capture folder to create (parents too)."),
) -> None:
    """Write an empty capture folder for `membank ingest captures`: README.txt (what goes where) and meta.json.

    The object alone: object.png + object_depth.png (16-bit mm) or object_depth.npy (float metres).

    Your hand grasping it, same still camera: grasp.png + grasp_depth.png (or .npy). Then intrinsics.json.

    Optional: keypoints.json (the hand's 21 joints), object_mask.png (the object in object.png).

    Fill in meta.json (category, part, task, event, hand side); nothing is overwritten.
    """
    from membank.ingest.captures import write_template

    try:
        written = write_template(folder)
    except FileExistsError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    for path in written:
        typer.echo(f"wrote {path}")
