"""The neural SDF: geometry network Omega (grid encoding + MLP) and appearance network Phi.

Paper (sec. 3.2, supp. A): Omega is a 2-layer MLP, hidden 64, ReLU, on the multi-resolution
grid encoding; it outputs the signed distance and a 16-dim feature f. Phi is a 3-layer MLP,
hidden 64, ReLU, sigmoid colour, on (f, view direction d).

Two choices of ours:
- Omega also sees the raw normalised position (3 extra inputs, as is common with grid
  encodings) so coarse, smooth shape does not have to live in the grid.
- The SDF is a residual on an analytic sphere prior ``|x| - r0``: far from every observation the
  field falls back to a closed sphere, so regions no view constrains (inside, or behind a
  partially seen object) stay "inside" and marching cubes returns one closed surface whose
  unseen part the uncertainty marks (u = 1). It also serves as the geometric initialisation.

One choice for speed: Omega's input (8 grid features + 3 coordinates = 11 columns) is zero-padded
to a multiple of 8. MKL's matrix products for the backward pass with an 11-column operand were
4-8x slower than with 16 on our CPUs (docs/speed.md, "The rebuild"); the padded weight columns
start at zero and get exactly zero gradient, so they stay zero and the network is the same function.
"""

from __future__ import annotations

import torch
from torch import nn

from .encoding import GridEncoding


class SDFNetwork(nn.Module):
    """Omega and Phi over the normalised cube; every input point is (N, 3) float32."""

    def __init__(self, encoding: GridEncoding, hidden: int = 64, feature_dim: int = 16,
                 appearance_hidden: int = 64, prior_radius: float = 0.7) -> None:
        super().__init__()
        self.encoding = encoding
        self.feature_dim = int(feature_dim)
        self.prior_radius = float(prior_radius)
        # Omega: 2 layers (in -> hidden -> 1 + feature), ReLU except the last. The first layer is
        # initialised as an (in -> hidden) layer, then given zero columns for the padded inputs.
        n_in = encoding.out_dim + 3
        self.n_pad = -n_in % 8
        first = nn.Linear(n_in, hidden)
        if self.n_pad:  # no second random initialisation: the other layers draw what they drew before
            first.weight = nn.Parameter(torch.cat([first.weight.detach(), torch.zeros(hidden, self.n_pad)], 1))
            first.in_features = n_in + self.n_pad
        self.geometry = nn.Sequential(first, nn.ReLU(inplace=True), nn.Linear(hidden, 1 + feature_dim))
        # Phi: 3 layers (f, d -> hidden -> hidden -> 3), ReLU except the last, then sigmoid.
        self.appearance = nn.Sequential(
            nn.Linear(feature_dim + 3, appearance_hidden), nn.ReLU(inplace=True),
            nn.Linear(appearance_hidden, appearance_hidden), nn.ReLU(inplace=True),
            nn.Linear(appearance_hidden, 3))
        # Start the residual at zero so training starts from the sphere prior.
        with torch.no_grad():
            self.geometry[-1].weight[0].mul_(0.01)
            self.geometry[-1].bias[0].zero_()

    def geometry_forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distance (N,) and feature (N, feature_dim) at normalised points x (N, 3)."""
        parts = [self.encoding(x), x]
        if self.n_pad:
            parts.append(x.new_zeros(len(x), self.n_pad))
        h = self.geometry(torch.cat(parts, 1))
        prior = torch.linalg.vector_norm(x, dim=1) - self.prior_radius
        return h[:, 0] + prior, h[:, 1:]

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        """(N,) signed distance in normalised units (negative inside)."""
        return self.geometry_forward(x)[0]

    def color(self, feature: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """(N, 3) RGB in [0, 1] from features (N, F) and unit view directions (N, 3)."""
        return torch.sigmoid(self.appearance(torch.cat([feature, direction], 1)))

    def mlp_parameters(self) -> list[nn.Parameter]:
        """The MLP weights (the grid table is updated by its own sparse optimiser)."""
        return list(self.geometry.parameters()) + list(self.appearance.parameters())
