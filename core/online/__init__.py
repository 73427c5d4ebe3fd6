"""The UA-Pose online loop: memory pool, uncertainty-triggered completion, uncertainty-aware sampling."""

from .completion import completion_due
from .loop import FrameRecord, OnlineRunner, first_frame_pose
from .pool import MemoryPool, PoolEntry, admission
from .sampling import geodesic_sample, greedy_unseen_cover, uncertainty_aware_sample, visible_faces
from .settings import VARIANTS, OnlineSettings, variant_settings

__all__ = [
    "FrameRecord", "MemoryPool", "OnlineRunner", "OnlineSettings", "PoolEntry", "VARIANTS", "admission",
    "completion_due", "first_frame_pose", "geodesic_sample", "greedy_unseen_cover",
    "uncertainty_aware_sample", "variant_settings", "visible_faces",
]
