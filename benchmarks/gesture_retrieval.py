"""Does gesture retrieval find the query's grasp type? Leave-one-out over mined synthetic triplets.

For each seed, `membank synth hoi4d` renders a clip set (kept under ``--work``; the same sets as
benchmarks/contact_mining.py) and every clip is mined with the default miner. Each triplet's gesture is
then a query against all the others (itself left out), and the figures are the share of the top-1 and
top-5 that have the query's grasp type (the sidecar's truth), for three similarities side by side: the
paper's cosine of canonical gestures (Alg. 1, :class:`pipeline.retrieval.GestureIndex`), a cosine of
gestures centred on the bank's mean gesture, and negative L2 distance. Queries are the mined (lifted)
gestures, then gestures made from the renderer's exact 3-D joints against the mined bank (the runtime's
case: a query hand from a detector against a bank lifted from depth).

Run: .venv/bin/python benchmarks/gesture_retrieval.py [--seeds 0,1,2] [--clips 12] [--work DIR]
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from membank import hand
from membank.ingest.contact import MiningOptions, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots


def _gestures(job: tuple[str, str]) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(mined gesture (63,), gesture of the exact joints (63,), grasp type) per triplet of one clip."""
    from pipeline.sim.clips import read_truth

    root, clip_id = job
    truth = read_truth(Path(root), clip_id)
    exact = np.asarray(truth["keypoints_3d"][truth["contact_frame"]], float)
    rows = mine_clip(Hoi4dClip(Hoi4dRoots.discover(Path(root)), clip_id), MiningOptions()).rows
    return [(np.asarray(r["gesture"], float).reshape(-1), hand.canonicalize(exact, r["hand_side"]).reshape(-1),
             truth["grasp_type"]) for r in rows]


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


SIMILARITIES = {
    "cosine (paper)": lambda q, b: _unit(q) @ _unit(b).T,
    "centred cosine": lambda q, b: _unit(q - b.mean(axis=0)) @ _unit(b - b.mean(axis=0)).T,
    "-L2": lambda q, b: -np.linalg.norm(q[:, None] - b[None], axis=-1),
}


def same_type_rate(similarity: np.ndarray, types: np.ndarray, k: int) -> float:
    """Share of the top-``k`` (self excluded: ``similarity`` is square, query i = stored i) of the query's type."""
    s = similarity.copy()
    np.fill_diagonal(s, -np.inf)
    top = np.argsort(-s, axis=1, kind="stable")[:, :k]
    return float((types[top] == types[:, None]).mean())


def main() -> None:
    from synth_sets import clip_ids, rendered_sets

    with rendered_sets(__doc__.splitlines()[0]) as (args, roots):
        jobs = [(str(root), c) for root in roots.values() for c in clip_ids(root)]
        with ProcessPoolExecutor(args.workers) as pool:
            found = [t for clip in pool.map(_gestures, jobs) for t in clip]
    mined = np.stack([f[0] for f in found])
    exact = np.stack([f[1] for f in found])
    types = np.array([f[2] for f in found])
    counts = ", ".join(f"{t} {int((types == t).sum())}" for t in sorted(set(types)))
    cos = SIMILARITIES["cosine (paper)"](mined, mined)[np.triu_indices(len(mined), 1)]
    print(f"{len(found)} triplets ({counts}); paper cosine between two triplets: median {np.median(cos):.3f}, "
          f"1st–99th percentile {np.percentile(cos, 1):.3f}–{np.percentile(cos, 99):.3f}")
    print(f"{'queries':<28} {'similarity':<16} {'top-1 same type':>15} {'top-5 same type':>15}")
    for label, queries in (("mined, leave-one-out", mined), ("exact joints vs mined bank", exact)):
        for name, sim in SIMILARITIES.items():
            s = sim(queries, mined)
            print(f"{label:<28} {name:<16} {same_type_rate(s, types, 1):15.2f} {same_type_rate(s, types, 5):15.2f}")


if __name__ == "__main__":
    main()
