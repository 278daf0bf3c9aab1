"""Reader of the real HOI4D on-disk layout (paths, videos, depth, masks, hand pickles, events, poses)."""

from membank.ingest.hoi4d.clip import ClipError, Hoi4dClip
from membank.ingest.hoi4d.paths import ClipId, Hoi4dRoots, read_clip_list

__all__ = ["ClipError", "ClipId", "Hoi4dClip", "Hoi4dRoots", "read_clip_list"]
