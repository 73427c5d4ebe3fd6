"""Settings of the UA-Pose online loop (SPEC sections 3-4; paper sections 3.3-3.4, supp. B).

:class:`OnlineSettings` is flat, so that ``cli/_settings.py`` turns each field into a ``--flag``; the
pose engine (:class:`~uapose.core.pose.PoseSettings`) and the model builder (``ModelSettings``) keep
their own settings. :class:`RunSettings` nests them with the single-image start's and the mask tracker's settings
(``RunSettings(online, pose, model, generated, tracker)``): the CLI,
the add-on and the bench build one and hand it to ``OnlineRunner``; its fields' metadata say which flag
prefix each part gets (``--sdf-steps``), and which pose flags are renamed because an input flag took the
name (``--depth-scale`` is the depth unit; the pose engine's Huber scale is ``--pose-depth-scale``). The defaults are the paper's: T_geo = 10 degrees, T_conf = 0.5,
T_complete = 0.7, a pool of at most 30 frames. The paper does not give K (frames sampled for a
rebuild); K = 12 here.

Variant flags reproduce the rows of the paper's Tables 2 and 4:

- ``baseline``: the uncertainty-agnostic baseline: the same pose engine, the initial model, no uncertainty
  filters in pose selection (T_u = 1, T_s = 0), no memory pool, no completion (not FoundationPose, whose
  networks are not here).
- ``no_completion``: uncertainty-aware pose estimation, the model is never rebuilt.
- ``complete_every_insert``: rebuild each time a frame joins the pool, not on the seen-IoU trigger.
- ``no_pool_filter``: frames join the pool on viewpoint novelty alone (no seen IoU > T_conf check).
- ``geodesic_sampling``: BundleSDF-style rotation farthest-point sampling of the rebuild views
  instead of uncertainty-aware sampling.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

START_MODES = ("refs", "first_frame", "model", "generated")
BAD_FRAME_POLICIES = ("skip", "stop")
POOL_FULL_POLICIES = ("replace", "keep")
VARIANTS = ("full", "baseline", "no_completion", "complete_every_insert", "no_pool_filter", "geodesic_sampling")


@dataclass
class OnlineSettings:
    """Memory pool, completion trigger, view sampling and start of :class:`OnlineRunner`."""

    # ---- start (the single-image start's own settings: core.generated.settings.GeneratedSettings)
    start: Literal["refs", "first_frame", "model", "generated"] = field(default="refs", metadata={
        "help": "initial model: posed references SEQ/refs (paper), the first test frame's RGB-D, a given mesh (--model-path), "
                "or a generated mesh from one RGB image (--generated-mesh, --reference-image; SPEC section 6)"})
    model_path: str = field(default="", metadata={
        "help": "mesh file for --start model (PLY with an 'uncertainty' vertex attribute keeps it; other files count as fully seen)"})
    track_only: bool = field(default=False, metadata={
        "help": "model-based tracking (FoundationPose's setting; what --model MESH sets): the start model counts as fully seen, no pool, no completion"})

    # ---- input units (0 = the SPEC's units, checked for plausibility; an explicit value skips the check)
    depth_scale: float = field(default=0.0, metadata={
        "help": "metres per depth-PNG unit (0 = millimetres, i.e. 0.001, checked: a masked median outside 0.1-10 m stops the run); e.g. 0.0001 for 0.1 mm units"})
    mesh_scale: float = field(default=0.0, metadata={
        "help": "metres per unit of the --model / --model-path mesh (0 = metres, checked: a diameter outside 5 mm-3 m stops the run); 0.001 for millimetres"})
    on_bad_frame: Literal["skip", "stop"] = field(default="skip", metadata={
        "help": "a frame that cannot be read or has no usable mask/depth: record it as failed in frames.csv and go on (skip), or stop the run (stop)"})

    # ---- memory pool (paper: T_geo = 10 deg, T_conf = 0.5, at most 30 frames)
    t_geo: float = field(default=10.0, metadata={
        "help": "T_geo (degrees): a frame joins the pool only if its rotation differs from the last added frame's by more"})
    t_conf: float = field(default=0.5, metadata={"help": "T_conf: a frame joins the pool only if its seen IoU exceeds this"})
    pool_max: int = field(default=30, metadata={"help": "largest memory pool (paper: 30)"})
    pool_keypoints: bool = field(default=True, metadata={
        "help": "the pose engine also matches keypoints against the pool's frames (their estimated poses), not only against the start's posed views: the confident frames carry the object frame round to sides the start never saw"})
    pool_full: Literal["replace", "keep"] = field(default="replace", metadata={
        "help": "a full pool: a new confident, novel frame replaces the entry whose viewpoint is closest to another entry (replace; completion goes on over long sequences), or the pool keeps its frames (keep)"})

    # ---- completion (paper: T_complete = 0.7; K is not given in the paper)
    t_complete: float = field(default=0.7, metadata={"help": "T_complete: rebuild the model when a frame's seen IoU falls below this"})
    k_views: int = field(default=12, metadata={
        "help": "K: pool frames used per rebuild (not given in the paper; 12 here)"})
    min_new_frames: int = field(default=1, metadata={
        "help": "rebuild only when at least this many frames joined the pool since the last build (a rebuild on unchanged views would give the same model; not in the paper)"})
    sampling_size: int = field(default=128, metadata={
        "help": "side (pixels) of the square crop around each pooled frame's mask that uncertainty-aware sampling renders to find the unseen surface that frame sees"})
    background_rebuild: bool = field(default=False, metadata={
        "help": "rebuild in a background thread while tracking goes on with the old model (the paper rebuilds synchronously)"})
    save_rebuilds: bool = field(default=True, metadata={"help": "write every rebuilt model to RUN/model/rebuild_NNN.ply"})

    # ---- variants (the paper's Table 2 / Table 4 rows)
    baseline: bool = field(default=False, metadata={
        "help": "uncertainty-agnostic baseline: the same engine from the initial model, no uncertainty filters (T_u = 1, T_s = 0), no pool, no completion"})
    no_completion: bool = field(default=False, metadata={"help": "ablation: never rebuild the model"})
    complete_every_insert: bool = field(default=False, metadata={
        "help": "ablation: rebuild on every pool insertion instead of the seen-IoU trigger"})
    no_pool_filter: bool = field(default=False, metadata={"help": "ablation: no seen-IoU (T_conf) filter on pool insertion"})
    geodesic_sampling: bool = field(default=False, metadata={
        "help": "ablation: geodesic (BundleSDF-style) farthest-rotation view sampling instead of uncertainty-aware sampling"})

    # ---- frames
    max_frames: int = field(default=0, metadata={"help": "process at most this many frames (0 = all)"})
    masks: Literal["given", "track", "auto"] = field(default="auto", metadata={
        "help": "object masks after frame 0: the sequence's files (given; a frame without one fails), a mask source from frame 0's mask on (track), or given where the file exists, else the source (auto)"})
    mask_source: Literal["tracker", "prior", "sam2"] = field(default="tracker", metadata={
        "help": "the mask source for --masks track/auto: the image-evidence tracker (core/masks, docs/masks.md), the model's projection checked against depth (prior; the old behaviour, which makes seen IoU compare the model with itself) or SAM 2's video predictor (sam2; needs pip install 'uapose[sam2]' and --sam2-checkpoint)"})
    second_look_iou: float = field(default=0.9, metadata={
        "help": "a tracked mask made behind a trusted pose but without a motion prediction (frame 1; after a flip, keypoint or relocalisation correction: its prior is the previous pose) is made again with the prior at the pose refined on it, and the pose step starts there, when that pose's silhouette overlaps the first prior's by less than this IoU (0 = never; docs/masks.md)"})
    sam2_checkpoint: str = field(default="", metadata={
        "help": "SAM 2 checkpoint file for --mask-source sam2 (nothing is downloaded)"})
    sam2_config: str = field(default="configs/sam2.1/sam2.1_hiera_t.yaml", metadata={
        "help": "the SAM 2 checkpoint's config inside the sam2 package (e.g. configs/sam2.1/sam2.1_hiera_l.yaml)"})
    sam2_device: str = field(default="cpu", metadata={"help": "torch device for SAM 2 (cpu, cuda)"})

    def __post_init__(self) -> None:
        if self.start not in START_MODES:
            raise ValueError(f"OnlineSettings.start: expected one of {START_MODES}, got {self.start!r}")
        if self.start == "model" and not self.model_path:
            raise ValueError("OnlineSettings.model_path: required with start='model'")
        if self.pool_max < 1:
            raise ValueError(f"OnlineSettings.pool_max: must be >= 1, got {self.pool_max}")
        if self.k_views < 2:
            raise ValueError(f"OnlineSettings.k_views: must be >= 2 (the first and the latest frame), got {self.k_views}")
        if self.t_geo < 0:
            raise ValueError(f"OnlineSettings.t_geo: must be >= 0 degrees, got {self.t_geo}")
        if self.sampling_size < 8:
            raise ValueError(f"OnlineSettings.sampling_size: must be >= 8 pixels, got {self.sampling_size}")
        if self.min_new_frames < 0 or self.max_frames < 0:
            raise ValueError("OnlineSettings.min_new_frames, max_frames: must be >= 0")
        if not 0.0 <= self.second_look_iou <= 1.0:
            raise ValueError(f"OnlineSettings.second_look_iou: must lie in [0, 1], got {self.second_look_iou}")
        if self.depth_scale < 0 or self.mesh_scale < 0:
            raise ValueError("OnlineSettings.depth_scale, mesh_scale: must be > 0 (or 0 for the default units)")
        if self.mask_source == "sam2" and not self.sam2_checkpoint:
            raise ValueError("OnlineSettings.sam2_checkpoint: required with mask_source='sam2' (--sam2-checkpoint FILE)")
        if self.on_bad_frame not in BAD_FRAME_POLICIES:
            raise ValueError(f"OnlineSettings.on_bad_frame: expected one of {BAD_FRAME_POLICIES}, got {self.on_bad_frame!r}")
        if self.pool_full not in POOL_FULL_POLICIES:
            raise ValueError(f"OnlineSettings.pool_full: expected one of {POOL_FULL_POLICIES}, got {self.pool_full!r}")
        if self.track_only and self.start != "model":
            raise ValueError("OnlineSettings.track_only: needs start='model' and a model_path (the mesh to track)")

    # ---- what the flags mean, in one place
    @property
    def variant(self) -> str:
        """The Table 2/4 row these flags select ("full" when none is set); "custom" for a mix."""
        on = [v for v in VARIANTS[1:] if getattr(self, v)]
        return "full" if not on else on[0] if len(on) == 1 else "custom"

    @property
    def uses_pool(self) -> bool:
        return not (self.baseline or self.track_only)

    @property
    def completes(self) -> bool:
        return not (self.baseline or self.no_completion or self.track_only)

    @property
    def uncertainty_filter(self) -> bool:
        """Whether pose selection drops hypotheses by uncertainty rate / seen IoU (T_u, T_s)."""
        return not self.baseline

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _pose_settings():
    from ..pose.settings import PoseSettings

    return PoseSettings()


def _model_settings():
    from ..model.settings import ModelSettings

    return ModelSettings()


def _generated_settings():
    from ..generated.settings import GeneratedSettings

    return GeneratedSettings()


def _tracker_settings():
    from ..masks.settings import MaskTrackerSettings

    return MaskTrackerSettings()


PARTS = ("online", "pose", "model", "generated", "tracker")


@dataclass
class RunSettings:
    """Everything one run needs, nested: the loop, the pose engine, the model builder, the single-image start
    and the built-in mask tracker.

    Built once by the CLI (``cli/_settings.dataclass_from_args(RunSettings, args)``), the add-on and the
    bench, and handed to ``OnlineRunner``. ``settings["online"]`` etc. also work (the add-on's older dict).
    """

    online: OnlineSettings = field(default_factory=OnlineSettings, metadata={
        "help": "the online loop (start, pool, completion, variants, input units)", "prefix": ""})
    pose: "object" = field(default_factory=_pose_settings, metadata={
        "help": "the pose engine (core.pose.PoseSettings)", "prefix": "",
        "renames": {"depth_scale": "pose-depth-scale"}})
    model: "object" = field(default_factory=_model_settings, metadata={
        "help": "the SDF model builder (core.model.settings.ModelSettings)", "prefix": "sdf-"})
    generated: "object" = field(default_factory=_generated_settings, metadata={
        "help": "the single-image start (core.generated.settings.GeneratedSettings)", "prefix": ""})
    tracker: "object" = field(default_factory=_tracker_settings, metadata={
        "help": "the built-in mask tracker of frames without a mask (core.masks.settings.MaskTrackerSettings)",
        "prefix": "tracker-"})

    def __post_init__(self) -> None:
        if self.online.start == "generated" and not (self.generated.generated_mesh and self.generated.reference_image):
            raise ValueError("--start generated: needs --generated-mesh MESH and --reference-image IMG")

    @staticmethod
    def field_classes() -> dict:
        """{field name: dataclass} of the parts (the annotations above are loose to keep imports light)."""
        from ..generated.settings import GeneratedSettings
        from ..masks.settings import MaskTrackerSettings
        from ..model.settings import ModelSettings
        from ..pose.settings import PoseSettings

        return {"online": OnlineSettings, "pose": PoseSettings, "model": ModelSettings, "generated": GeneratedSettings,
                "tracker": MaskTrackerSettings}

    def __getitem__(self, key: str):
        if key not in PARTS:
            raise KeyError(key)
        return getattr(self, key)

    def __setitem__(self, key: str, value) -> None:
        if key not in PARTS:
            raise KeyError(key)
        setattr(self, key, value)

    def to_dict(self) -> dict:
        return {k: dataclasses.asdict(getattr(self, k)) for k in PARTS}


def variant_settings(variant: str, **overrides) -> OnlineSettings:
    """The :class:`OnlineSettings` of one Table 2/4 row (``"full"`` or a flag name), plus overrides."""
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    flags = {} if variant == "full" else {variant: True}
    return OnlineSettings(**{**flags, **overrides})
