"""Build the hybrid object model M = (E, U) from posed RGB-D views (SPEC section 2, paper sec. 3.2).

::

    model = build_model(views, ModelSettings())
    model.mesh            # ObjectMesh in the views' object frame (metres), colours + uncertainty
    model.stats           # timings (sdf_s, mc_s, colors_s, uncertainty_s, total_s, cpu_s), sizes, losses
    model.save(folder); HybridModel.load(folder)

Steps: normalise (``normalize.py``) -> train the neural SDF (``train.py``) -> marching cubes and
colours (``extract.py``) -> per-vertex uncertainty (``uncertainty.py``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numba
import numpy as np
import torch

from ..mesh import ObjectMesh, load_mesh
from .encoding import GridEncoding
from .extract import carve_free_space, marching_cubes, sdf_volume, vertex_colors
from .network import SDFNetwork
from .normalize import Normalization, fit_normalization, views_point_cloud
from .rays import make_ray_bank
from .settings import ModelSettings
from .train import train_sdf
from .uncertainty import compute_uncertainty

PLY_NAME = "model.ply"
JSON_NAME = "model.json"


@dataclass
class HybridModel:
    """The hybrid object representation: closed coloured mesh with per-vertex uncertainty."""

    mesh: ObjectMesh
    """Mesh in the build views' object frame (metres), vertex colours, ``uncertainty`` (0 seen, 1 unseen)."""
    normalization: Normalization
    """Object frame -> the SDF's normalised cube."""
    settings: ModelSettings
    stats: dict
    """Timings (``normalize_s``, ``sdf_s``, ``mc_s``, ``colors_s``, ``uncertainty_s``, ``total_s`` wall
    seconds, ``cpu_s`` process CPU seconds), sizes (``n_vertices``, ``n_faces``, ...), final losses."""
    view_info: list[dict] = field(default_factory=list)
    """Per build view: ``name``, ``K``, ``pose``, ``weight``, ``size`` (saved in the JSON)."""
    views: list = field(default_factory=list, repr=False)
    """The build views themselves (in memory only, not saved)."""
    network: SDFNetwork | None = field(default=None, repr=False)
    """The trained SDF (in memory only, not saved)."""

    def save(self, folder: str | Path) -> Path:
        """Write ``folder/model.ply`` (colours + ``uncertainty``) and ``folder/model.json``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.mesh.save_ply(folder / PLY_NAME)
        meta = {
            "format": "uapose-hybrid-model/1",
            "normalization": self.normalization.to_dict(),
            "settings": dataclasses.asdict(self.settings),
            "stats": _jsonable(self.stats),
            "views": _jsonable(self.view_info),
        }
        (folder / JSON_NAME).write_text(json.dumps(meta, indent=1))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> "HybridModel":
        """Read a folder written by :meth:`save`."""
        folder = Path(folder)
        meta_path = folder / JSON_NAME
        if not meta_path.is_file():
            raise FileNotFoundError(f"{meta_path}: missing (not a saved hybrid model folder)")
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{meta_path}: not valid JSON ({e})") from None
        known = {f.name for f in dataclasses.fields(ModelSettings)}
        settings = ModelSettings(**{k: v for k, v in meta.get("settings", {}).items() if k in known})
        return cls(mesh=load_mesh(folder / PLY_NAME), normalization=Normalization.from_dict(meta["normalization"]),
                   settings=settings, stats=meta.get("stats", {}), view_info=meta.get("views", []))


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def _check_views(views, weights) -> None:
    if not views:
        raise ValueError("views: need at least one posed RGB-D view")
    for i, v in enumerate(views):
        for name in ("rgb", "depth", "mask", "K", "pose"):
            if getattr(v, name, None) is None:
                raise ValueError(f"views[{i}]: missing {name} (building a model needs rgb, depth, mask, K and pose)")
        if v.rgb.dtype != np.uint8 or v.rgb.ndim != 3:
            raise ValueError(f"views[{i}].rgb: expected (H, W, 3) uint8, got {v.rgb.shape} {v.rgb.dtype}")
        if np.asarray(v.pose).shape != (4, 4):
            raise ValueError(f"views[{i}].pose: expected (4, 4), got {np.asarray(v.pose).shape}")
    if weights is not None and any(w < 0 for w in weights):
        raise ValueError("weights: must be non-negative")


def make_network(settings: ModelSettings) -> SDFNetwork:
    """A freshly initialised SDF network, deterministic under ``settings.seed``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed)
        gen = torch.Generator().manual_seed(settings.seed)
        enc = GridEncoding(settings.levels, settings.base_resolution, settings.finest_resolution,
                           settings.features_per_level, settings.log2_table_size, generator=gen)
        return SDFNetwork(enc, settings.hidden, settings.feature_dim, settings.appearance_hidden,
                          settings.prior_radius)


def build_model(views: list, settings: ModelSettings | None = None, weights: list[float] | None = None,
                progress: Callable[[str], None] | None = None, rasterizer=None,
                uncertainty_views: list | None = None,
                on_stage: Callable[[str, float], None] | None = None) -> HybridModel:
    """Train the SDF on ``views``, extract the closed coloured mesh, label seen / unseen vertices.

    Args:
        views: ``core.sequence.Frame`` list, each with rgb (H, W, 3) uint8, depth (H, W) metres,
            mask (H, W) bool, K (3, 3) and pose (4, 4, object-to-camera). The mesh comes out in
            the frame of these poses, in metres.
        settings: :class:`ModelSettings` (paper defaults).
        weights: optional per-view loss weight (e.g. lower for augmented views).
        progress: called with one line of text per stage / logged training step (for a log).
        on_stage: called as ``on_stage(stage, fraction)`` with stage "normalise" (0), "sdf" (the
            fraction of training steps done), "marching_cubes" (0.95), "uncertainty" (1): structured
            progress for a progress bar (the online loop uses it; no log text to parse).
        rasterizer: for the uncertainty; default ``core.raster.get_rasterizer()``.
        uncertainty_views: the views whose visibility marks vertices seen (default: ``views``);
            e.g. only the real frames when augmented views of a generated mesh also supervise.
    """
    settings = settings or ModelSettings()
    _check_views(views, weights)
    previous = torch.get_num_threads(), numba.get_num_threads()
    if settings.threads > 0:
        torch.set_num_threads(settings.threads)
        numba.set_num_threads(min(settings.threads, numba.config.NUMBA_NUM_THREADS))
    try:
        return _build(views, settings, weights, progress, rasterizer, uncertainty_views, on_stage)
    finally:
        torch.set_num_threads(previous[0])
        numba.set_num_threads(previous[1])


def _build(views, settings: ModelSettings, weights, progress, rasterizer, uncertainty_views,
           on_stage=None) -> HybridModel:
    say = progress or (lambda msg: None)
    stage = on_stage or (lambda name, fraction: None)
    stats: dict = {"n_views": len(views)}
    t0 = time.perf_counter()
    c0 = time.process_time()  # CPU seconds: on a machine shared with other work, wall time overstates

    norm = fit_normalization(views_point_cloud(views, seed=settings.seed), settings.margin)
    bank = make_ray_bank(views, norm, weights, settings.ring_px)
    stats["normalize_s"] = time.perf_counter() - t0
    stats["n_foreground_pixels"] = int(len(bank.fg_view))
    stats["n_background_pixels"] = int(len(bank.bg_view))
    say(f"normalised: cube half side {norm.half_size_m * 100:.1f} cm, "
        f"{len(bank.fg_view)} object / {len(bank.bg_view)} background pixels")
    stage("normalise", 0.0)

    t = time.perf_counter()
    net = make_network(settings)
    gen = torch.Generator().manual_seed(settings.seed)

    def on_step(step, total, rec):
        say(f"sdf step {step + 1}/{total}: loss {rec['loss']:.4f} surface rmse {rec['surface_rmse_mm']:.2f} mm "
            f"colour {rec['color']:.3f} empty {rec['empty']:.4f} eikonal {rec['eikonal']:.4f} "
            f"({rec['elapsed_s']:.1f} s)")
        stage("sdf", (step + 1) / max(1, total))

    train_stats = train_sdf(net, bank, norm, settings, gen, on_step)
    stats["sdf_s"] = time.perf_counter() - t
    stats["losses"] = train_stats["history"][-1] if train_stats["history"] else {}
    stats["points_per_step"] = train_stats["points_per_step"]

    t = time.perf_counter()
    volume = sdf_volume(net, settings.mc_resolution)
    if settings.carve_free_space:
        stats["carved_nodes"] = carve_free_space(volume, norm, views, settings.truncation,
                                                 gap_px=settings.carve_gap_px)
    vertices, faces = marching_cubes(volume, norm)
    stats["mc_s"] = time.perf_counter() - t
    say(f"marching cubes: {len(vertices)} vertices, {len(faces)} faces ({stats['mc_s']:.1f} s)")
    stage("marching_cubes", 0.95)

    t = time.perf_counter()
    colors = vertex_colors(net, norm, vertices, faces)
    stats["colors_s"] = time.perf_counter() - t

    t = time.perf_counter()
    mesh = ObjectMesh(vertices, faces, colors)
    mesh.uncertainty = compute_uncertainty(mesh, views if uncertainty_views is None else uncertainty_views,
                                           rasterizer, settings.visibility_tolerance or None)
    stats["uncertainty_s"] = time.perf_counter() - t
    stats["n_vertices"] = int(len(vertices))
    stats["n_faces"] = int(len(faces))
    stats["seen_fraction"] = mesh.seen_fraction
    stats["total_s"] = time.perf_counter() - t0
    stats["cpu_s"] = time.process_time() - c0
    say(f"uncertainty: {100 * mesh.seen_fraction:.0f}% of vertices seen; total {stats['total_s']:.1f} s")
    stage("uncertainty", 1.0)

    w = weights if weights is not None else [1.0] * len(views)
    info = [{"name": v.name, "K": np.asarray(v.K).tolist(), "pose": np.asarray(v.pose).tolist(),
             "weight": float(wi), "size": list(v.depth.shape)} for v, wi in zip(views, w)]
    return HybridModel(mesh, norm, settings, stats, info, list(views), net)
