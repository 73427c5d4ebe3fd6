"""Multi-resolution grid encoding (Instant-NGP style) with fused numba kernels and sparse updates.

The paper (supp. A) uses 4 levels from resolution 16 to 128, 2 features per level and a hash
table of 2^22 entries. A level of resolution ``r`` has ``(r + 1)^3`` grid vertices; whenever that
fits in the table (true for every level up to r = 160 with 2^22 entries, so for all four paper
levels) Instant-NGP indexes the level one-to-one, without hashing. We do the same: a level is
dense when it fits and spatially hashed (``x*1 ^ y*2654435761 ^ z*805459861 mod T``, the
Instant-NGP paper's hash) when it does not, so the paper's settings give exactly a dense grid.

Why custom kernels: in plain torch the gather / ``index_add_`` over 8 corners x 4 levels and
the dense Adam update of the whole table (about 5 M floats) dominate a training step. Here:

- the forward pass is one fused, parallel numba loop (corner rows and trilinear interpolation
  as nested lerps in registers, the 8 corners written out);
- the backward pass scatters into a persistent gradient buffer and flags and lists which table
  rows it touched (one thread per level: levels own disjoint rows, so the sum order is fixed and
  training is deterministic);
- :class:`SparseGridAdam` updates only the listed rows; points whose output gradient is exactly
  zero (free-space samples once their hinge is inactive) touch none. Skipping rows whose
  gradient is zero is what Instant-NGP does too; untouched rows keep their moments (lazy Adam).

Positions get no gradient: the eikonal term uses finite differences (see ``train.py``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch

# Instant-NGP's spatial hash primes (Mueller et al. 2022, eq. 4); the first is 1 for coherence.
_PRIME_Y = 2654435761
_PRIME_Z = 805459861


@nb.njit(inline="always")
def _cell(x, r):
    """Lower cell corner and fraction of one normalised coordinate x in [-1, 1] at resolution r."""
    p = (x * 0.5 + 0.5) * r
    i = int(math.floor(p))
    if i < 0:
        i = 0
    elif i > r - 1:
        i = r - 1
    f = p - i
    if f < 0.0:
        f = 0.0
    elif f > 1.0:
        f = 1.0
    return i, f


@nb.njit(inline="always")
def _hash(ix, iy, iz, offset, size):
    h = np.uint64(ix) ^ (np.uint64(iy) * np.uint64(_PRIME_Y)) ^ (np.uint64(iz) * np.uint64(_PRIME_Z))
    return offset + np.int64(h % np.uint64(size))


@nb.njit(inline="always")
def _rows(ix, iy, iz, r, offset, hashed, size):
    """Table rows of the 8 cell corners with lower corner (ix, iy, iz) at one level.

    Corner k has offsets (k & 1, k >> 1 & 1, k >> 2 & 1) along (x, y, z).
    """
    if hashed:
        return (_hash(ix, iy, iz, offset, size), _hash(ix + 1, iy, iz, offset, size),
                _hash(ix, iy + 1, iz, offset, size), _hash(ix + 1, iy + 1, iz, offset, size),
                _hash(ix, iy, iz + 1, offset, size), _hash(ix + 1, iy, iz + 1, offset, size),
                _hash(ix, iy + 1, iz + 1, offset, size), _hash(ix + 1, iy + 1, iz + 1, offset, size))
    sy = r + 1
    sz = sy * sy
    i0 = offset + ix + sy * iy + sz * iz
    return (i0, i0 + 1, i0 + sy, i0 + sy + 1, i0 + sz, i0 + sz + 1, i0 + sz + sy, i0 + sz + sy + 1)


@nb.njit(parallel=True, fastmath=True, cache=True)
def _encode_kernel(x, table, res, offsets, hashed, sizes, out):
    n_points = x.shape[0]
    n_levels = res.shape[0]
    n_feat = table.shape[1]
    for n in nb.prange(n_points):
        for lev in range(n_levels):
            r = res[lev]
            ix, fx = _cell(x[n, 0], r)
            iy, fy = _cell(x[n, 1], r)
            iz, fz = _cell(x[n, 2], r)
            c = _rows(ix, iy, iz, r, offsets[lev], hashed[lev], sizes[lev])
            for f in range(n_feat):
                # trilinear interpolation as nested lerps: half the multiplications of the 8 weights,
                # and 2x faster here than the weighted sum
                a = table[c[0], f] + fx * (table[c[1], f] - table[c[0], f])
                b = table[c[2], f] + fx * (table[c[3], f] - table[c[2], f])
                d = table[c[4], f] + fx * (table[c[5], f] - table[c[4], f])
                e = table[c[6], f] + fx * (table[c[7], f] - table[c[6], f])
                a = a + fy * (b - a)
                d = d + fy * (e - d)
                out[n, lev * n_feat + f] = a + fz * (d - a)


@nb.njit(inline="always")
def _add_row(grad_table, touched, rows, count, lev, idx, w, grad_out, n, base, n_feat):
    if not touched[idx]:  # list the row once: the optimiser visits only listed rows
        touched[idx] = True
        rows[count[lev]] = idx
        count[lev] += 1
    for f in range(n_feat):
        grad_table[idx, f] += w * grad_out[n, base + f]


@nb.njit(parallel=True, fastmath=True, cache=True)
def _scatter_kernel(x, grad_out, res, offsets, hashed, sizes, grad_table, touched, rows, count):
    """Accumulate d loss / d table into the first F columns of ``grad_table``, flag and list the rows.

    Level ``lev`` lists its newly touched rows in ``rows[offsets[lev]:offsets[lev] + count[lev]]``
    (its own rows' slots, so levels never share a slot).
    """
    n_points = x.shape[0]
    n_levels = res.shape[0]
    n_feat = grad_out.shape[1] // n_levels
    for lev in nb.prange(n_levels):  # levels own disjoint rows: no races, fixed summation order
        r = res[lev]
        base = lev * n_feat
        lst = rows[offsets[lev]:offsets[lev] + sizes[lev]]
        for n in range(n_points):
            nonzero = False
            for f in range(n_feat):
                if grad_out[n, base + f] != 0.0:
                    nonzero = True
            if not nonzero:  # e.g. free-space samples whose hinge is inactive: leave rows untouched
                continue
            ix, fx = _cell(x[n, 0], r)
            iy, fy = _cell(x[n, 1], r)
            iz, fz = _cell(x[n, 2], r)
            c = _rows(ix, iy, iz, r, offsets[lev], hashed[lev], sizes[lev])
            gx = 1.0 - fx
            gy = 1.0 - fy
            gz = 1.0 - fz
            w00 = gy * gz
            w10 = fy * gz
            w01 = gy * fz
            w11 = fy * fz
            _add_row(grad_table, touched, lst, count, lev, c[0], gx * w00, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[1], fx * w00, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[2], gx * w10, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[3], fx * w10, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[4], gx * w01, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[5], fx * w01, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[6], gx * w11, grad_out, n, base, n_feat)
            _add_row(grad_table, touched, lst, count, lev, c[7], fx * w11, grad_out, n, base, n_feat)


@nb.njit(parallel=True, fastmath=True, cache=True)
def _sparse_adam_kernel(table, state, touched, rows, count, offsets, lr, beta1, beta2, eps, bc1, bc2):
    """``state`` (rows, 3 F) holds per row [gradient, first moment, second moment].

    Only the rows the scatter listed are visited (about 2 % of the table in a training step:
    scanning the whole table's flags cost more than updating them). Each row's update depends on
    that row alone, so the visiting order does not change the result.
    """
    n_feat = table.shape[1]
    for lev in nb.prange(count.shape[0]):
        for j in range(count[lev]):
            idx = rows[offsets[lev] + j]
            for f in range(n_feat):
                g = state[idx, f]
                m = beta1 * state[idx, n_feat + f] + (1.0 - beta1) * g
                v = beta2 * state[idx, 2 * n_feat + f] + (1.0 - beta2) * g * g
                state[idx, n_feat + f] = m
                state[idx, 2 * n_feat + f] = v
                table[idx, f] -= lr * (m / bc1) / (math.sqrt(v / bc2) + eps)
                state[idx, f] = 0.0
            touched[idx] = False
        count[lev] = 0


def _zeros(shape: tuple[int, int]) -> np.ndarray:
    """A float32 array of zeros on transparent huge pages where the system offers them.

    The table (20 MB) and its gradient and Adam state (59 MB) are read and written at random rows every
    training step; on 4 KiB pages most of those accesses also miss the TLB. numpy advises huge pages for
    large ``np.empty`` buffers (not for ``np.zeros``, whose calloc memory it leaves alone), so: empty, then fill.
    """
    out = np.empty(shape, np.float32)
    out.fill(0.0)
    return out


def level_resolutions(levels: int, base_resolution: int, finest_resolution: int) -> list[int]:
    """Per-level grid resolutions, geometric from ``base`` to ``finest`` (16, 32, 64, 128 by default)."""
    if levels < 1 or base_resolution < 1 or finest_resolution < base_resolution:
        raise ValueError(f"grid levels: need levels >= 1 and 1 <= base <= finest, got {levels}, "
                         f"{base_resolution}, {finest_resolution}")
    if levels == 1:
        return [int(base_resolution)]
    growth = (finest_resolution / base_resolution) ** (1.0 / (levels - 1))
    return [int(round(base_resolution * growth**lev)) for lev in range(levels)]


class _EncodeFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, anchor: torch.Tensor, encoding: "GridEncoding") -> torch.Tensor:  # type: ignore[override]
        out = encoding.encode_numpy(x.detach().numpy())
        ctx.encoding = encoding
        ctx.save_for_backward(x)
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):  # type: ignore[override]
        (x,) = ctx.saved_tensors
        ctx.encoding.accumulate_grad(x.detach().numpy(), grad_out.contiguous().numpy())
        return None, torch.zeros_like(ctx.encoding.anchor), None


class GridEncoding(torch.nn.Module):
    """Multi-resolution trilinear feature grid over the normalised cube [-1, 1]^3.

    Input (N, 3) float32 points, output (N, levels * features). The table is a plain tensor
    (not an ``nn.Parameter``): its gradient lives in :attr:`grad` (a view of :attr:`state`) and
    is consumed by :class:`SparseGridAdam`, which only touches the rows that received gradient.
    """

    def __init__(self, levels: int = 4, base_resolution: int = 16, finest_resolution: int = 128,
                 features: int = 2, log2_table_size: int = 22, init_scale: float = 1e-4,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.resolutions = level_resolutions(levels, base_resolution, finest_resolution)
        self.features = int(features)
        table_size = 2 ** int(log2_table_size)
        sizes, hashed = [], []
        for r in self.resolutions:
            dense = (r + 1) ** 3
            sizes.append(min(dense, table_size))
            hashed.append(dense > table_size)
        self.res = np.asarray(self.resolutions, np.int64)
        self.sizes = np.asarray(sizes, np.int64)
        self.hashed = np.asarray(hashed, np.bool_)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.int64)
        n_rows = int(self.sizes.sum())
        table = torch.from_numpy(_zeros((n_rows, self.features)))
        table.copy_((torch.rand(n_rows, self.features, generator=generator) * 2 - 1) * init_scale)
        self.register_buffer("table", table)
        # Per row [gradient, Adam first moment, Adam second moment], interleaved so that the
        # backward scatter and the optimiser step touch one cache line per row, not three.
        self.state = _zeros((n_rows, 3 * self.features))
        self._touched = np.zeros(n_rows, np.bool_)
        # The touched rows listed per level (level l in its own slots rows[offsets[l]:...]) and counted.
        self._touched_rows = np.empty(n_rows, np.int64)
        self._touched_count = np.zeros(len(self.resolutions), np.int64)
        # An empty tensor that requires grad, so autograd calls our backward even though the
        # table itself is not an autograd leaf (its gradient goes to ``self.grad``).
        self.anchor = torch.zeros(0, requires_grad=True)

    @property
    def out_dim(self) -> int:
        return len(self.resolutions) * self.features

    @property
    def n_rows(self) -> int:
        return int(self.sizes.sum())

    def encode_numpy(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) float32 in [-1, 1] -> (N, out_dim) float32 (no autograd)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"x: expected (N, 3) points, got {x.shape}")
        out = np.empty((len(x), self.out_dim), np.float32)
        _encode_kernel(x, self.table.numpy(), self.res, self.offsets, self.hashed, self.sizes, out)
        return out

    def accumulate_grad(self, x: np.ndarray, grad_out: np.ndarray) -> None:
        """Add d loss / d table of points ``x`` (N, 3) with output gradient (N, out_dim)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        _scatter_kernel(x, np.ascontiguousarray(grad_out, np.float32), self.res, self.offsets,
                        self.hashed, self.sizes, self.state, self._touched, self._touched_rows,
                        self._touched_count)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3) -> (N, out_dim); differentiable with respect to the table only."""
        if x.dtype != torch.float32:
            x = x.float()
        return _EncodeFunction.apply(x.contiguous(), self.anchor, self)

    @property
    def grad(self) -> np.ndarray:
        """(rows, F) accumulated d loss / d table since the last optimiser step."""
        return self.state[:, :self.features]

    @property
    def n_touched(self) -> int:
        """Table rows with gradient waiting for the next optimiser step."""
        return int(self._touched_count.sum())


class SparseGridAdam:
    """Adam on the rows of a :class:`GridEncoding` table that received gradient this step."""

    def __init__(self, encoding: GridEncoding, lr: float = 1e-2, betas: tuple[float, float] = (0.9, 0.99),
                 eps: float = 1e-15) -> None:
        self.encoding = encoding
        self.lr = float(lr)
        self.betas = (float(betas[0]), float(betas[1]))
        self.eps = float(eps)
        self.t = 0  # the moments live in encoding.state

    def step(self) -> None:
        """Apply one update and clear the accumulated gradient."""
        self.t += 1
        b1, b2 = self.betas
        e = self.encoding
        _sparse_adam_kernel(e.table.numpy(), e.state, e._touched, e._touched_rows, e._touched_count, e.offsets,
                            self.lr, b1, b2, self.eps, 1.0 - b1**self.t, 1.0 - b2**self.t)
