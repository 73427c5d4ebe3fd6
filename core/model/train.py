"""SDF training from posed RGB-D views (paper sec. 3.2): colour, near-surface, empty-space, eikonal.

Per step, ``batch_rays`` rays (a fraction from foreground pixels, the rest from background
pixels) give:

- **near-surface samples** (foreground): ``n_band`` stratified samples over the truncation band,
  along-ray offsets ``s`` in ``[-lambda, +lambda / 2]`` around the observed depth (the paper's
  integration interval). Target SDF ``-s`` (positive in front of the surface). ``L_s`` is their
  mean squared error in units of ``lambda``.
- **colour** (on ``color_rays`` of the foreground rays: colour needs fewer rays than geometry,
  and the appearance MLP is the costliest per sample): the band samples, weighted by the
  bell-shaped density ``sigmoid(a s) sigmoid(-a s)`` of their SDF (normalised along the ray),
  composite the appearance network's colours; ``L_c`` is the mean L2 norm of the error (paper
  eq. 5). The density uses a detached SDF: geometry is set
  by depth, colour must not pull the surface. ``a`` is chosen so the density's standard deviation
  is ``lambda / 4``: the band then holds essentially all of it.
- **empty-space samples**: ``n_free`` stratified samples between the cube entry and
  ``depth - lambda`` on foreground rays, and ``n_background`` along the whole in-cube part of
  background rays. ``L_e`` is the mean squared hinge ``relu(-sdf) / lambda``: free space must be
  outside (positive); it carves the silhouettes (visual hull) without fixing distances, which a
  ray does not measure away from its hit.
- **eikonal**: ``|grad sdf| = 1`` by forward differences (step half a finest grid cell) at a
  subset of band samples plus uniform points in the cube (keeps the unconstrained field regular
  so marching cubes finds no spurious sheets). Finite differences, as in Neuralangelo, also
  spread the constraint across grid cells and need no double backward through the encoding.

Total ``w_c L_c + w_e L_e + w_s L_s + w_eik L_eik`` (paper eq. 6; weights in ``ModelSettings``).
Free-space samples whose hinge is inactive have an exactly zero gradient and cost no grid update.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Callable

import torch

from .encoding import SparseGridAdam
from .network import SDFNetwork
from .normalize import Normalization
from .rays import RayBank, sample_rays

if TYPE_CHECKING:
    from .settings import ModelSettings


def _stratified(n_rays: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """(n_rays, n) stratified fractions in [0, 1)."""
    return (torch.arange(n, dtype=torch.float32) + torch.rand(n_rays, n, generator=generator)) / n


def bell_density(sdf: torch.Tensor, sharpness: float) -> torch.Tensor:
    """The paper's bell-shaped weight ``sigmoid(a s) * sigmoid(-a s)`` (NeuS logistic density / a)."""
    return torch.sigmoid(sharpness * sdf) * torch.sigmoid(-sharpness * sdf)


def train_sdf(net: SDFNetwork, bank: RayBank, norm: Normalization, settings: "ModelSettings",
              generator: torch.Generator,
              progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """Run ``settings.steps`` optimisation steps on ``net``; returns loss statistics.

    ``progress(step, total, losses)`` is called every ``settings.log_every`` steps.
    """
    s = settings
    lam = s.truncation * norm.scale            # truncation in normalised units
    sharp = 4.0 * math.pi / (math.sqrt(3.0) * lam)  # density std = lam / 4
    h_fd = 0.5 * 2.0 / net.encoding.resolutions[-1]  # half a finest cell
    n_fg = int(round(s.batch_rays * s.foreground_fraction))
    n_bg = s.batch_rays - n_fg
    if len(bank.bg_view) == 0:
        n_fg, n_bg = s.batch_rays, 0
    nb_, nf_, ng_ = s.n_band, s.n_free, s.n_background
    n_eik_band = min(s.n_eikonal_band, n_fg * nb_)
    n_c = min(s.color_rays, n_fg)

    opt_mlp = torch.optim.Adam(net.mlp_parameters(), lr=s.lr_mlp, betas=(0.9, 0.99), fused=True)
    opt_grid = SparseGridAdam(net.encoding, lr=s.lr_grid)
    history: list[dict] = []
    t_start = time.perf_counter()
    for step in range(s.steps):
        # exponential decay to 10 % of the initial learning rates at the last step
        decay = 0.1 ** (step / max(s.steps - 1, 1))
        for g in opt_mlp.param_groups:
            g["lr"] = s.lr_mlp * decay
        opt_grid.lr = s.lr_grid * decay

        b = sample_rays(bank, n_fg, n_bg, generator, s.background_ring_fraction)
        o, d = b.origin, b.direction
        dnorm = torch.linalg.vector_norm(d, dim=1)          # normalised units per metre of depth
        dmetric = dnorm / norm.scale                          # metres along the ray per metre of depth
        # --- near-surface band (foreground rays)
        z = b.depth[:n_fg]
        s_metric = (-1.0 + 1.5 * _stratified(n_fg, nb_, generator)) * s.truncation   # (n_fg, nb)
        t_band = z[:, None] + s_metric / dmetric[:n_fg, None]
        x_band = o[:n_fg, None] + t_band[..., None] * d[:n_fg, None]
        target = -s_metric * norm.scale
        # --- free space in front of the band (foreground rays)
        t_lo = b.t_near[:n_fg]
        t_hi = (z - s.truncation / dmetric[:n_fg]).clamp_min(t_lo)
        t_free = t_lo[:, None] + (t_hi - t_lo)[:, None] * _stratified(n_fg, nf_, generator)
        x_free = o[:n_fg, None] + t_free[..., None] * d[:n_fg, None]
        free_valid = (t_hi > t_lo)[:, None].expand(-1, nf_)
        # --- background rays: empty up to the truncation in front of their depth reading (a hand in
        # front of the object must not carve the object behind it), the whole in-cube segment without one
        tn, tf = b.t_near[n_fg:], b.t_far[n_fg:]
        z_bg = b.depth[n_fg:]
        tf = torch.where(z_bg > 0, torch.minimum(tf, z_bg - s.truncation / dmetric[n_fg:]), tf)
        bg_hit = tf > tn
        t_bg = tn[:, None] + (tf - tn).clamp_min(0)[:, None] * _stratified(n_bg, ng_, generator)
        x_bg = o[n_fg:, None] + t_bg[..., None] * d[n_fg:, None]
        # --- eikonal points: a subset of band samples and uniform points, plus +h offsets
        x_band_flat = x_band.reshape(-1, 3)
        eik_idx = torch.randint(len(x_band_flat), (n_eik_band,), generator=generator)
        x_rand = torch.rand(s.n_eikonal_uniform, 3, generator=generator) * 2 - 1
        x_eik = torch.cat([x_band_flat[eik_idx], x_rand])
        offsets = torch.eye(3) * h_fd
        x_fd = (x_eik[None] + offsets[:, None]).reshape(-1, 3)

        pts = torch.cat([x_band_flat, x_free.reshape(-1, 3), x_bg.reshape(-1, 3), x_rand, x_fd])
        sdf_all, feat_all = net.geometry_forward(pts.clamp(-1, 1).contiguous())
        i0 = n_fg * nb_
        i1 = i0 + n_fg * nf_
        i2 = i1 + n_bg * ng_
        i3 = i2 + len(x_rand)
        sdf_band = sdf_all[:i0].view(n_fg, nb_)
        sdf_free = sdf_all[i0:i1].view(n_fg, nf_)
        sdf_bg = sdf_all[i1:i2].view(n_bg, ng_)
        sdf_eik0 = torch.cat([sdf_all[:i0][eik_idx], sdf_all[i2:i3]])
        sdf_fd = sdf_all[i3:].view(3, -1)
        grad = (sdf_fd - sdf_eik0[None]) / h_fd

        w_fg = b.weight[:n_fg]
        w_bg = b.weight[n_fg:] * bg_hit.float()
        # L_s: near-surface, in units of lambda
        l_s = ((((sdf_band - target) / lam) ** 2).mean(1) * w_fg).sum() / w_fg.sum().clamp_min(1e-8)
        # L_e: empty space, squared hinge in units of lambda
        e_free = (torch.relu(-sdf_free / lam) ** 2 * free_valid).sum(1) / max(nf_, 1) * w_fg
        e_bg = (torch.relu(-sdf_bg / lam) ** 2).sum(1) / max(ng_, 1) * w_bg
        l_e = (e_free.sum() + e_bg.sum()) / (w_fg.sum() + w_bg.sum()).clamp_min(1e-8)
        # L_c: colour by volume rendering over the band, on the first n_c foreground rays
        dirs = (d[:n_c] / dnorm[:n_c, None])[:, None].expand(-1, nb_, -1).reshape(-1, 3)
        rgb = net.color(feat_all[:n_c * nb_], dirs).view(n_c, nb_, 3)
        wgt = bell_density(sdf_band[:n_c].detach(), sharp)
        wgt = wgt / (wgt.sum(1, keepdim=True) + 1e-8)
        c = (wgt[..., None] * rgb).sum(1)
        w_c = w_fg[:n_c]
        l_c = (torch.linalg.vector_norm(c - b.rgb[:n_c], dim=1) * w_c).sum() / w_c.sum().clamp_min(1e-8)
        # L_eik
        l_eik = ((torch.linalg.vector_norm(grad, dim=0) - 1.0) ** 2).mean() if grad.numel() else torch.zeros(())

        loss = s.w_color * l_c + s.w_empty * l_e + s.w_surface * l_s + s.w_eikonal * l_eik
        opt_mlp.zero_grad(set_to_none=True)
        loss.backward()
        opt_mlp.step()
        opt_grid.step()

        if step % s.log_every == 0 or step == s.steps - 1:
            rec = {"step": step, "loss": loss.item(), "color": l_c.item(), "empty": l_e.item(),
                   "surface": l_s.item(), "eikonal": l_eik.item(),
                   "surface_rmse_mm": l_s.item() ** 0.5 * s.truncation * 1000.0,
                   "elapsed_s": time.perf_counter() - t_start}
            history.append(rec)
            if progress is not None:
                progress(step, s.steps, rec)
    return {"history": history, "points_per_step": int(len(pts)), "train_s": time.perf_counter() - t_start}
