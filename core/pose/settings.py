"""Settings of the pose engine (SPEC section 3; paper section 3.3 and supp. B).

One flat dataclass so that ``cli/_settings.py`` turns every field into a ``--flag`` with its
help. The paper's protocol is the default: 42 x 12 = 504 hypotheses, 5 refinement iterations on
the first frame and 2 on later frames, T_u = T_s = 0.5; except that after 2 iterations only the 64
best-scoring hypotheses are refined further (``prune_keep``; 0 refines all 504 five times, as the paper),
and those first 2 iterations render a simplified model (``prune_faces``): the same registrations in less
than half the time (docs/pose.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PoseSettings:
    """Hypotheses, refinement, scoring and selection settings of :class:`PoseEstimator`."""

    # ---- hypotheses (paper: N_v = 42, N_in = 12)
    n_views: int = field(default=42, metadata={"help": "N_v: icosphere viewpoints of the first-frame hypotheses"})
    n_inplane: int = field(default=12, metadata={"help": "N_in: in-plane rotations per viewpoint"})
    init_depth_offset: float = field(default=0.5, metadata={
        "help": "hypothesis centre depth = median mask depth + this x model radius (0 = the paper's median depth)"})

    # ---- refinement (paper: 5 iterations on the first frame, 2 when tracking)
    iters_register: int = field(default=5, metadata={"help": "refinement iterations (renders) per hypothesis on the first frame"})
    iters_track: int = field(default=2, metadata={"help": "refinement iterations per tracked frame"})
    track_velocity: float = field(default=1.0, metadata={
        "help": "start tracking from the previous pose moved on by this fraction of the last frame's motion (0 = the paper: the previous pose)"})
    relocalize_after: int = field(default=3, metadata={
        "help": "after this many tracked frames in a row that fail the filters on seen surface (seen IoU < T_s with uncertainty rate <= T_u), try a fresh registration (0 = never, the paper)"})
    gn_steps: int = field(default=3, metadata={
        "help": "Gauss-Newton steps per iteration (re-associating the rendered points; one render per iteration)"})
    refine_size: int = field(default=64, metadata={"help": "crop side (pixels) of the refinement renders on the first frame"})
    track_size: int = field(default=128, metadata={"help": "crop side (pixels) of the refinement renders when tracking"})
    crop_margin: float = field(default=1.2, metadata={"help": "crop side = projected bounding-sphere diameter x this"})
    max_points: int = field(default=1200, metadata={"help": "rendered surface points used per hypothesis and iteration (plus all contour points)"})
    depth_scale: float = field(default=0.004, metadata={"help": "Huber scale (m) of the point-to-plane depth residual"})
    depth_reject: float = field(default=0.04, metadata={"help": "depth associations further than this (m) are outliers"})
    w_depth: float = field(default=1.0, metadata={"help": "weight of the point-to-plane depth term"})
    sil_scale: float = field(default=2.0, metadata={"help": "Huber scale (pixels) of the silhouette (mask distance) residual"})
    w_sil: float = field(default=1.0, metadata={"help": "weight of the silhouette term"})
    photo_scale: float = field(default=0.5, metadata={"help": "Huber scale of the normalised-intensity residual"})
    w_photo: float = field(default=0.3, metadata={"help": "weight of the photometric term"})
    photo_gate: float = field(default=2.0, metadata={
        "help": "photometric term only on points whose depth residual is below this x depth-scale"})
    photo_weak: float = field(default=0.05, metadata={
        "help": "the photometric term acts only along directions whose geometric curvature is below this x the largest (0 = everywhere)"})
    photo_iters: int = field(default=2, metadata={
        "help": "the photometric term acts in the last N iterations of a refinement (geometry alone before)"})
    photo_blur_start: float = field(default=4.0, metadata={
        "help": "Gaussian sigma (pixels) of the photometric gradient in its first iteration (coarse to fine down to --photo-blur)"})
    photo_blur: float = field(default=1.5, metadata={"help": "Gaussian sigma (pixels) of the photometric gradient in the last iteration"})
    w_unseen: float = field(default=0.1, metadata={
        "help": "weight of refinement residuals on the model's unseen surface, relative to seen surface (1 = no weighting, as the paper's learned refiner)"})
    lm_damping: float = field(default=1e-3, metadata={"help": "Levenberg-Marquardt damping (fraction of the diagonal)"})
    lm_floor: float = field(default=0.02, metadata={
        "help": "damping of every direction by this fraction of the mean curvature (tames directions the data barely constrain)"})
    max_rot_step: float = field(default=12.0, metadata={"help": "largest rotation update per Gauss-Newton step (degrees)"})
    max_trans_step: float = field(default=0.03, metadata={"help": "largest translation update per Gauss-Newton step (m)"})

    # ---- scoring
    score_size: int = field(default=96, metadata={"help": "crop side (pixels) of the scoring renders"})
    score_depth_tol: float = field(default=0.01, metadata={"help": "depth inlier tolerance (m) of the score"})
    score_w_depth: float = field(default=1.0, metadata={"help": "score weight of the depth-inlier overlap"})
    score_w_iou: float = field(default=0.5, metadata={"help": "score weight of the mask IoU"})
    score_w_color: float = field(default=1.0, metadata={"help": "score weight of the colour agreement (chromaticity correlation on depth inliers)"})
    occlusion_aware: bool = field(default=True, metadata={
        "help": "score, seen IoU and uncertainty rate skip rendered pixels hidden by an observed occluder (False: SPEC section 2 literally)"})

    # ---- flips (ours: appearance decides between a pose and its 180-degree flips; core/pose/flips.py)
    flip_test: bool = field(default=True, metadata={
        "help": "after registration, test the chosen pose against its 180-degree flips about the model's principal axes by appearance (a*b* colour on the pixels where the two differ)"})
    flip_geo_tol: float = field(default=0.05, metadata={
        "help": "a flip is a rival when its geometric fit (depth-agreeing pixels over the mask union, seen and unseen surface) is within this of the pose's"})
    flip_margin: float = field(default=3.0, metadata={
        "help": "a rival wins (or loses) when its mean a*b* error on the disagreement pixels is lower (higher) by this"})
    flip_min_pixels: int = field(default=30, metadata={
        "help": "fewest disagreement pixels (128 px crop) for the appearance to decide; fewer with a rival = ambiguous"})
    flip_support: float = field(default=0.1, metadata={
        "help": "ambiguity test (1 - texture error / flat-colour error on the seen pixels): a pose with a rival flip that shows mostly unseen surface needs at least this (and block t >= 2); a pose of a partial model below minus this (and t <= -2) is contradicted by its texture"})
    flip_check_every: int = field(default=10, metadata={
        "help": "when tracking, re-check the flips every N frames and whenever seen IoU falls below T_s (0 = never)"})

    # ---- keypoints (ours: SIFT matches to the posed start views, 3D from depth; core/pose/keypoints.py)
    keypoints: bool = field(default=True, metadata={
        "help": "weigh keypoint evidence from the posed start views (references or frame 0): SIFT matches with 3D points from depth, a RANSAC rigid fit as an extra hypothesis"})
    kp_every: int = field(default=1, metadata={
        "help": "when tracking, match keypoints every N frames and whenever seen IoU falls below T_s (0 = only on registration)"})
    kp_previous: bool = field(default=False, metadata={
        "help": "also match against the previous matched frame at its estimated pose (visual odometry: its real texture covers surface the model never saw, but its errors add up; docs/pose.md)"})
    kp_side: int = field(default=160, metadata={
        "help": "object crops are resized to this side (pixels) for SIFT: small objects gain features, large ones cost less (0 = as captured)"})
    kp_min_inliers: int = field(default=12, metadata={"help": "fewest RANSAC inliers for a keypoint pose to count"})
    kp_inlier_dist: float = field(default=0.006, metadata={"help": "distance (m) within which a pose explains a keypoint match"})
    w_kp: float = field(default=1.0, metadata={
        "help": "weight of the keypoint term in refinement (point-to-point on the RANSAC inliers, per match; 0 = keypoints only as hypotheses)"})
    kp_scale: float = field(default=0.004, metadata={"help": "Huber scale (m) of the keypoint term"})
    kp_gain: float = field(default=2.0, metadata={
        "help": "the keypoint pose replaces the tracked one when, refined, it explains this many times the matches the tracked pose does (and fits the depth about as well)"})

    # ---- selection (paper: T_u = T_s = 0.5)
    t_u: float = field(default=0.5, metadata={"help": "T_u: drop a hypothesis whose uncertainty rate exceeds this"})
    t_s: float = field(default=0.5, metadata={"help": "T_s: drop a hypothesis whose seen IoU is below this"})

    # ---- pruning of the first-frame hypotheses (ours; docs/pose.md: the same registrations in half the time)
    prune_keep: int = field(default=64, metadata={
        "help": "after --prune-after iterations refine only the K best-scoring hypotheses further (0 = all, the paper)"})
    prune_after: int = field(default=2, metadata={"help": "iterations of every hypothesis before pruning (with --prune-keep > 0)"})
    prune_faces: int = field(default=2000, metadata={
        "help": "before pruning, render the hypotheses with the model simplified to about this many faces (at the "
                "refinement crop most of a scan's faces are smaller than a pixel; 0 = the full model)"})

    # ---- frames
    min_valid_pixels: int = field(default=30, metadata={"help": "a frame needs this many mask pixels with valid depth"})
    rasterizer: str = field(default="auto", metadata={"help": "rasteriser backend (core.raster.get_rasterizer)"})

    def __post_init__(self) -> None:
        if not 0.0 <= self.w_unseen <= 1.0:
            raise ValueError(f"PoseSettings.w_unseen: must be in [0, 1], got {self.w_unseen}")
        for name in ("n_views", "n_inplane", "gn_steps", "refine_size", "track_size", "score_size", "max_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"PoseSettings.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("iters_register", "iters_track", "prune_keep", "prune_after", "prune_faces", "photo_iters",
                     "relocalize_after",
                     "kp_every", "kp_min_inliers", "kp_side"):
            if getattr(self, name) < 0:
                raise ValueError(f"PoseSettings.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("depth_scale", "depth_reject", "sil_scale", "photo_scale", "crop_margin", "score_depth_tol",
                     "max_rot_step", "max_trans_step", "kp_inlier_dist", "kp_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PoseSettings.{name}: must be > 0, got {getattr(self, name)}")
