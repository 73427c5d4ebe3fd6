"""Settings of one model build (no torch import: the command line reads them cheaply)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ModelSettings:
    """Settings of one model build; defaults follow the paper's supp. A where it gives a value."""

    # --- grid encoding (paper: 4 levels, 16..128, 2 features, table 2^22)
    levels: int = field(default=4, metadata={"help": "grid encoding levels (paper: 4)"})
    base_resolution: int = field(default=16, metadata={"help": "coarsest grid resolution (paper: 16)"})
    finest_resolution: int = field(default=128, metadata={"help": "finest grid resolution (paper: 128)"})
    features_per_level: int = field(default=2, metadata={"help": "features per grid level (paper: 2)"})
    log2_table_size: int = field(default=22, metadata={
        "help": "log2 of the per-level table size (paper: 22); a level that fits is stored densely, as Instant-NGP does"})
    # --- networks (paper: geometry 2x64 ReLU -> SDF + 16-dim feature; appearance 3x64, sigmoid)
    hidden: int = field(default=64, metadata={"help": "geometry MLP hidden width (paper: 64)"})
    feature_dim: int = field(default=16, metadata={"help": "geometry feature passed to the appearance MLP (paper: 16)"})
    appearance_hidden: int = field(default=64, metadata={"help": "appearance MLP hidden width (paper: 64)"})
    prior_radius: float = field(default=0.7, metadata={
        "help": "radius (normalised cube units) of the sphere prior the SDF is a residual on; unobserved space stays inside it"})
    # --- training (paper: 2048 rays, 500 steps, truncation 1 cm, w_c 100, w_e 1, w_s 1000)
    steps: int = field(default=500, metadata={"help": "SDF training steps (paper: 500)"})
    batch_rays: int = field(default=2048, metadata={"help": "rays per step (paper: 2048)"})
    foreground_fraction: float = field(default=0.75, metadata={
        "help": "fraction of the rays drawn from object-mask pixels (the rest: background pixels, free space)"})
    truncation: float = field(default=0.01, metadata={"help": "truncation distance lambda in metres (paper: 0.01)"})
    n_band: int = field(default=5, metadata={"help": "samples per foreground ray in the band [depth - lambda, depth + lambda/2]"})
    n_free: int = field(default=2, metadata={"help": "free-space samples per foreground ray in front of the band"})
    n_background: int = field(default=3, metadata={"help": "free-space samples per background ray"})
    background_ring_fraction: float = field(default=0.5, metadata={
        "help": "fraction of the background rays drawn from a ring of ring_px pixels around the mask"})
    ring_px: int = field(default=12, metadata={"help": "width in pixels of the background ring around the mask"})
    color_rays: int = field(default=768, metadata={"help": "foreground rays per step that also get the colour loss"})
    n_eikonal_band: int = field(default=256, metadata={"help": "band samples per step that also get the eikonal term"})
    n_eikonal_uniform: int = field(default=128, metadata={"help": "uniform points in the cube per step with the eikonal term"})
    w_color: float = field(default=1000.0, metadata={
        "help": "colour loss weight w_c (paper: 100; 1000 here, see docs/model.md: sharper colours, same geometry)"})
    w_empty: float = field(default=1.0, metadata={"help": "empty-space loss weight w_e (paper: 1)"})
    w_surface: float = field(default=1000.0, metadata={"help": "near-surface loss weight w_s (paper: 1000)"})
    w_eikonal: float = field(default=10.0, metadata={"help": "eikonal loss weight w_eik (paper: not given)"})
    lr_grid: float = field(default=1e-2, metadata={"help": "Adam learning rate of the grid table"})
    lr_mlp: float = field(default=2e-3, metadata={"help": "Adam learning rate of the MLPs"})
    # --- normalisation, extraction, uncertainty
    margin: float = field(default=0.25, metadata={"help": "padding of the normalisation cube around the observed points (relative)"})
    carve_free_space: bool = field(default=True, metadata={
        "help": "before marching cubes, mark grid nodes that a view's depth shows empty (more than the truncation "
                "in front of it) as outside (docs/model.md)"})
    carve_gap_px: int = field(default=6, metadata={
        "help": "carving: a pixel without a depth reading within this many pixels of one takes the nearest reading "
                "(a dropout strip along a depth jump); farther from any it is far background"})
    mc_resolution: int = field(default=128, metadata={"help": "marching-cubes grid nodes per axis over the cube"})
    visibility_tolerance: float = field(default=0.0, metadata={
        "help": "z-buffer tolerance (m) of the seen test at normal incidence; 0: 2 percent of the mesh radius, at least 2 mm"})
    seed: int = field(default=0, metadata={"help": "random seed (network init and ray sampling)"})
    threads: int = field(default=1, metadata={
        "help": "threads of torch and of the numba kernels during the build (0: leave both as they are). "
                "1 by default: on a 2-core machine shared with other work, thread pools that spin at barriers "
                "made a step 1.8x (numba, 2 threads) to 5x (torch, 2 threads) slower than serial"})
    log_every: int = field(default=100, metadata={"help": "report training losses every N steps"})

    def __post_init__(self) -> None:
        for name in ("levels", "base_resolution", "finest_resolution", "features_per_level", "steps",
                     "batch_rays", "n_band", "mc_resolution", "hidden", "feature_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"ModelSettings.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("n_free", "n_background", "n_eikonal_band", "n_eikonal_uniform", "color_rays", "ring_px"):
            if getattr(self, name) < 0:
                raise ValueError(f"ModelSettings.{name}: must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.foreground_fraction <= 1.0:
            raise ValueError(f"ModelSettings.foreground_fraction: must lie in (0, 1], got {self.foreground_fraction}")
        if self.truncation <= 0:
            raise ValueError(f"ModelSettings.truncation: must be > 0 metres, got {self.truncation}")
