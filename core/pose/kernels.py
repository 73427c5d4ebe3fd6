"""Numba kernels of the render-and-compare refiner and scorer, one thread per hypothesis (``prange``).

Everything per hypothesis and per rendered pixel lives here so that numpy never materialises
(N, H, W, ...) temporaries; ``refiner.py`` and ``scorer.py`` hold the logic that is not hot.

Pose updates are parametrised about the object centre ``p = R c + t`` (camera frame): a point
moves as ``X' = p + exp(phi) (X - p) + rho``, which decouples rotation from translation far
better than rotating about the camera origin. For a residual with gradient ``a`` (3,) with
respect to ``X``, the Jacobian row is ``[a, (X - p) x a]``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_OCCLUDER_TOL = 0.01
"""Depth margin (m) of the free-space test of the silhouette term: outside the mask, only a reading
more than this behind a model point proves the point should not be there."""

_EDGE_PX = 2.0
_EDGE_MAX_PX = 12.0
"""Where outside the observed mask boundary (frame pixels) the silhouette term looks for the first reading that
tells the object's own edge from an occluder's (``_object_edge``): sensors lose depth along every depth jump."""


@nb.njit(cache=True)
def _bilinear(img, u, v):
    H, W = img.shape
    u0 = int(math.floor(u))
    v0 = int(math.floor(v))
    if u0 < 0:
        u0 = 0
    if v0 < 0:
        v0 = 0
    if u0 > W - 2:
        u0 = W - 2
    if v0 > H - 2:
        v0 = H - 2
    a = u - u0
    b = v - v0
    return ((1 - a) * (1 - b) * img[v0, u0] + a * (1 - b) * img[v0, u0 + 1]
            + (1 - a) * b * img[v0 + 1, u0] + a * b * img[v0 + 1, u0 + 1])


@nb.njit(cache=True)
def _huber(r, k):
    """Huber weight of a residual ``r`` already divided by its scale."""
    a = abs(r)
    return 1.0 if a <= k else k / a


@nb.njit(cache=True)
def _accumulate(H, g, J, r, w):
    for i in range(6):
        g[i] += w * J[i] * r
        for j in range(i, 6):
            H[i, j] += w * J[i] * J[j]


@nb.njit(cache=True)
def _scaled_full(H, radius):
    """((6,) scales, (6, 6) full symmetric matrix) of the upper triangle of ``H`` in radius-scaled
    coordinates: rotation components times ``radius`` (a rotation of phi moves the object's surface
    by about radius * phi), so translation and rotation compare in metres. ``radius`` = 1 only
    mirrors the triangle."""
    sc = np.empty(6)
    for i in range(6):
        sc[i] = 1.0 if i < 3 else 1.0 / radius
    A = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            A[i, j] = (H[i, j] if j >= i else H[j, i]) * sc[i] * sc[j]
    return sc, A


@nb.njit(cache=True)
def _solve6(H, g, damping, floor, radius):
    """Damped Gauss-Newton step ``-(H' + damping diag(H') + floor mean(diag H') I)^-1 g'`` by Cholesky.

    The rotation part is scaled by ``radius`` first (a rotation of phi moves the object's surface by
    about radius * phi), so that translation and rotation are compared in metres. ``floor`` damps
    every direction by a fraction of the mean curvature: a direction the data barely constrain (a
    cylinder's turn about its axis, seen without texture) then gets a small step instead of one
    blown up by a near-zero curvature, which made the tracked soup can spin. Zeros when singular.
    """
    sc, A = _scaled_full(H, radius)
    gs = np.empty(6)
    tr = 0.0
    for i in range(6):
        tr += A[i, i]
    eps = floor * tr / 6.0 + 1e-12
    for i in range(6):
        gs[i] = g[i] * sc[i]
        A[i, i] += damping * A[i, i] + eps
    L = np.zeros((6, 6))
    for i in range(6):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return np.zeros(6)
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = -gs[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.empty(6)
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    for i in range(6):
        x[i] *= sc[i]
    return x


@nb.njit(cache=True)
def _add_where_weak(H, g, Hp, gp, w, radius, weak):
    """``H += w P Hp P``, ``g += w P gp`` with ``P`` passing the directions that ``H`` constrains weakly.

    In radius-scaled coordinates (as :func:`_solve6`), ``H = V diag(l) V^T``; direction i passes
    with factor ``1 / (1 + (l_i / (weak * max l))^2)``. Texture then decides only what geometry
    cannot (a cylinder's turn about its axis) and cannot pull a well-constrained pose towards a
    wrong texture match (measured: the power drill lost track with the full photometric term).
    ``weak`` <= 0 adds the photometric term unfiltered.
    """
    if weak <= 0.0:
        for a in range(6):
            g[a] += w * gp[a]
            for b in range(6):
                H[a, b] += w * Hp[a, b]
        return
    sc, A = _scaled_full(H, radius)
    lam, V = np.linalg.eigh(A)
    top = max(lam[5], 1e-30)
    f = np.empty(6)
    for i in range(6):
        x = max(lam[i], 0.0) / (weak * top)
        f[i] = 1.0 / (1.0 + x * x)
    # In scaled coordinates y = S^-1 x the filter is Q = V diag(f) V^T; in the update's own
    # coordinates it is P = S Q S^-1. The photometric cost seen through it, of P x, adds
    # P^T Hp P to the system matrix and P^T gp to the gradient.
    Pm = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += V[i, k] * f[k] * V[j, k]
            Pm[i, j] = acc * sc[i] / sc[j]
    _, Hsym = _scaled_full(Hp, 1.0)
    T1 = Pm.T @ Hsym @ Pm
    t2 = Pm.T @ gp
    for a in range(6):
        g[a] += w * t2[a]
        for b in range(6):
            H[a, b] += w * T1[a, b]


@nb.njit(cache=True)
def _object_edge(u, v, s, gx, gy, sil_scale, z, obs_depth):
    """Is the observed mask boundary nearest to frame pixel (u, v) the object's own edge, not an occluder's?

    ``s`` is the mask's signed distance there (pixels, positive outside), (gx, gy) its gradient / ``sil_scale``,
    ``z`` the model point's depth. Beyond that boundary the first pixel with a reading (from ``_EDGE_PX`` to
    ``_EDGE_MAX_PX`` outside it) decides: it lies behind the model point at the object's own edge, in front of
    it at an occluder's (a hand over the object), whose edge says nothing about where the object ends. With no
    usable gradient, no reading in that range or the frame's border reached, the boundary counts as the object's.
    """
    Himg, Wimg = obs_depth.shape
    g0 = gx * sil_scale
    g1 = gy * sil_scale
    gn = math.sqrt(g0 * g0 + g1 * g1)
    if gn < 1e-6:
        return True
    # March outward from the boundary to the first pixel with a reading: sensors lose depth along every depth
    # jump, an object's own edge as much as an occluder's, so the first reading decides, not a fixed pixel.
    k = _EDGE_PX
    while k <= _EDGE_MAX_PX:
        step = k - s  # along the unit gradient, from (u, v) past the boundary
        uo = u + step * g0 / gn
        vo = v + step * g1 / gn
        if uo < 0.0 or vo < 0.0 or uo > Wimg - 1 or vo > Himg - 1:
            return True
        d = obs_depth[int(vo + 0.5), int(uo + 0.5)]
        if d > 0.0:
            return d > z + _OCCLUDER_TOL
        k += 1.0
    return True


@nb.njit(cache=True)
def _so3_exp(w):
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    R = np.eye(3)
    if th < 1e-12:
        return R
    k0, k1, k2 = w[0] / th, w[1] / th, w[2] / th
    c, s = math.cos(th), math.sin(th)
    C = 1.0 - c
    R[0, 0] = c + k0 * k0 * C
    R[0, 1] = k0 * k1 * C - k2 * s
    R[0, 2] = k0 * k2 * C + k1 * s
    R[1, 0] = k1 * k0 * C + k2 * s
    R[1, 1] = c + k1 * k1 * C
    R[1, 2] = k1 * k2 * C - k0 * s
    R[2, 0] = k2 * k0 * C - k1 * s
    R[2, 1] = k2 * k1 * C + k0 * s
    R[2, 2] = c + k2 * k2 * C
    return R


@nb.njit(cache=True)
def _row(J, a0, a1, a2, q0, q1, q2):
    """Jacobian row ``[a, q x a]`` of a residual with gradient ``a`` w.r.t. the point."""
    J[0] = a0
    J[1] = a1
    J[2] = a2
    J[3] = q1 * a2 - q2 * a1
    J[4] = q2 * a0 - q0 * a2
    J[5] = q0 * a1 - q1 * a0


@nb.njit(cache=True)
def _gather(depth_r, face_r, Kc, R, t, vertices, faces, face_normals, vphoto, vseen, max_points,
            P, Nrm, G, C, W):
    """Rendered pixels -> object-frame points, normals, model photometric value, contour flags and
    weights (``vseen`` interpolated); returns the count."""
    h, w = depth_r.shape
    count = 0
    for v in range(h):
        for u in range(w):
            if face_r[v, u] >= 0:
                count += 1
    if count == 0:
        return 0
    stride = (count + max_points - 1) // max_points
    fx, fy, cx, cy = Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2]
    m = 0
    idx = 0
    for v in range(h):
        for u in range(w):
            f = face_r[v, u]
            if f < 0:
                continue
            contour = False
            if u > 0 and face_r[v, u - 1] < 0:
                contour = True
            elif u < w - 1 and face_r[v, u + 1] < 0:
                contour = True
            elif v > 0 and face_r[v - 1, u] < 0:
                contour = True
            elif v < h - 1 and face_r[v + 1, u] < 0:
                contour = True
            take = contour or (idx % stride == 0)
            idx += 1
            if not take or m >= P.shape[0]:
                continue
            z = depth_r[v, u]
            xc0 = (u - cx) * z / fx - t[0]
            xc1 = (v - cy) * z / fy - t[1]
            xc2 = z - t[2]
            # object frame: R^T (X - t)
            p0 = R[0, 0] * xc0 + R[1, 0] * xc1 + R[2, 0] * xc2
            p1 = R[0, 1] * xc0 + R[1, 1] * xc1 + R[2, 1] * xc2
            p2 = R[0, 2] * xc0 + R[1, 2] * xc1 + R[2, 2] * xc2
            n0, n1, n2 = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
            # The normal must face the camera (open meshes show their inside through holes).
            nc0 = R[0, 0] * n0 + R[0, 1] * n1 + R[0, 2] * n2
            nc1 = R[1, 0] * n0 + R[1, 1] * n1 + R[1, 2] * n2
            nc2 = R[2, 0] * n0 + R[2, 1] * n1 + R[2, 2] * n2
            if nc0 * (u - cx) / fx + nc1 * (v - cy) / fy + nc2 > 0:
                n0, n1, n2 = -n0, -n1, -n2
            # Model photometric value: barycentric interpolation of the vertex values on face f.
            ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
            e10 = vertices[ib, 0] - vertices[ia, 0]
            e11 = vertices[ib, 1] - vertices[ia, 1]
            e12 = vertices[ib, 2] - vertices[ia, 2]
            e20 = vertices[ic, 0] - vertices[ia, 0]
            e21 = vertices[ic, 1] - vertices[ia, 1]
            e22 = vertices[ic, 2] - vertices[ia, 2]
            q0 = p0 - vertices[ia, 0]
            q1 = p1 - vertices[ia, 1]
            q2 = p2 - vertices[ia, 2]
            d00 = e10 * e10 + e11 * e11 + e12 * e12
            d01 = e10 * e20 + e11 * e21 + e12 * e22
            d11 = e20 * e20 + e21 * e21 + e22 * e22
            d20 = q0 * e10 + q1 * e11 + q2 * e12
            d21 = q0 * e20 + q1 * e21 + q2 * e22
            den = d00 * d11 - d01 * d01
            if den > 1e-30:
                bb = (d11 * d20 - d01 * d21) / den
                bc = (d00 * d21 - d01 * d20) / den
                bb = min(max(bb, 0.0), 1.0)
                bc = min(max(bc, 0.0), 1.0 - bb)
            else:
                bb = 0.0
                bc = 0.0
            ba = 1.0 - bb - bc
            G[m] = ba * vphoto[ia] + bb * vphoto[ib] + bc * vphoto[ic]
            W[m] = ba * vseen[ia] + bb * vseen[ib] + bc * vseen[ic]
            P[m, 0] = p0
            P[m, 1] = p1
            P[m, 2] = p2
            Nrm[m, 0] = n0
            Nrm[m, 1] = n1
            Nrm[m, 2] = n2
            C[m] = contour
            m += 1
    return m


@nb.njit(cache=True)
def _gn_steps(T, P, Nrm, G, C, W, m, center, K, obs_depth, obs_mask, photo, pgrad, sdf, sgrad, rx0, ry0, steps,
              params, half_px, kp_obj, kp_cam):
    """``steps`` robust Gauss-Newton / LM updates of pose ``T`` (4, 4) in place; returns the last inlier count.

    The intensity and mask-distance maps cover a region of the frame whose pixel (0, 0) is frame
    pixel (rx0, ry0); a point projecting outside it gets neither term.

    ``kp_obj``, ``kp_cam``: (M, 3) keypoint correspondences (object point, observed camera point), M may
    be 0: a point-to-point term (Huber at ``kp_scale``, dropped beyond ``kp_reject``) that holds the
    pose where depth and outline cannot (a can's turn about its axis).

    ``half_px``: half a render pixel in frame pixels. A rendered contour pixel's centre lies that far
    inside the rendered silhouette, so its target signed distance is ``-half_px``, not 0 (without
    this the silhouette term pulls every pose towards the camera by a pixel).
    """
    depth_scale, depth_reject, w_depth = params[0], params[1], params[2]
    sil_scale, w_sil, photo_scale, w_photo = params[3], params[4], params[5], params[6]
    damping, max_rot, max_trans = params[7], params[8], params[9]
    photo_gate, floor, radius, photo_weak = params[10], params[11], params[12], params[13]
    w_unseen = params[14]
    w_kp, kp_scale, kp_reject = params[15], params[16], params[17]
    n_kp = kp_obj.shape[0] if w_kp > 0.0 else 0
    Himg, Wimg = obs_depth.shape
    Hr, Wr = sdf.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    R = T[:3, :3].copy()
    t = T[:3, 3].copy()
    J = np.empty(6)
    n_in = 0
    for _ in range(steps):
        pc0 = R[0, 0] * center[0] + R[0, 1] * center[1] + R[0, 2] * center[2] + t[0]
        pc1 = R[1, 0] * center[0] + R[1, 1] * center[1] + R[1, 2] * center[2] + t[1]
        pc2 = R[2, 0] * center[0] + R[2, 1] * center[1] + R[2, 2] * center[2] + t[2]
        # Pass 1: intensity normalisation (mean / std of model and observed intensities on the
        # points that land on the observed object), so the term is blind to gain and offset.
        so = 0.0
        so2 = 0.0
        sm = 0.0
        sm2 = 0.0
        nph = 0
        for i in range(m):
            x0 = R[0, 0] * P[i, 0] + R[0, 1] * P[i, 1] + R[0, 2] * P[i, 2] + t[0]
            x1 = R[1, 0] * P[i, 0] + R[1, 1] * P[i, 1] + R[1, 2] * P[i, 2] + t[1]
            x2 = R[2, 0] * P[i, 0] + R[2, 1] * P[i, 1] + R[2, 2] * P[i, 2] + t[2]
            if x2 <= 1e-4:
                continue
            u = fx * x0 / x2 + cx
            v = fy * x1 / x2 + cy
            if u < 0.0 or v < 0.0 or u > Wimg - 1 or v > Himg - 1:
                continue
            ui = int(u + 0.5)
            vi = int(v + 0.5)
            if not obs_mask[vi, ui]:
                continue
            ur = u - rx0
            vr = v - ry0
            if ur < 0.0 or vr < 0.0 or ur > Wr - 1 or vr > Hr - 1:
                continue
            io = _bilinear(photo, ur, vr)
            so += io
            so2 += io * io
            sm += G[i]
            sm2 += G[i] * G[i]
            nph += 1
        use_photo = nph >= 20 and w_photo > 0.0
        mo = 0.0
        mm = 0.0
        ino = 1.0
        inm = 1.0
        if use_photo:
            mo = so / nph
            mm = sm / nph
            vo = so2 / nph - mo * mo
            vm = sm2 / nph - mm * mm
            if vo < 1e-6 or vm < 1e-6:
                use_photo = False  # a textureless object or region: the term carries no information
            else:
                ino = 1.0 / math.sqrt(vo)
                inm = 1.0 / math.sqrt(vm)
        Hd = np.zeros((6, 6))
        gd = np.zeros(6)
        Hs = np.zeros((6, 6))
        gs = np.zeros(6)
        Hp = np.zeros((6, 6))
        gp = np.zeros(6)
        n_in = 0
        for i in range(m):
            x0 = R[0, 0] * P[i, 0] + R[0, 1] * P[i, 1] + R[0, 2] * P[i, 2] + t[0]
            x1 = R[1, 0] * P[i, 0] + R[1, 1] * P[i, 1] + R[1, 2] * P[i, 2] + t[1]
            x2 = R[2, 0] * P[i, 0] + R[2, 1] * P[i, 1] + R[2, 2] * P[i, 2] + t[2]
            if x2 <= 1e-4:
                continue
            u = fx * x0 / x2 + cx
            v = fy * x1 / x2 + cy
            if u < 0.0 or v < 0.0 or u > Wimg - 1 or v > Himg - 1:
                continue
            q0, q1, q2 = x0 - pc0, x1 - pc1, x2 - pc2
            # Unseen surface is a guess: it counts w_unseen as much as seen surface (W = seen fraction).
            wp = w_unseen + (1.0 - w_unseen) * W[i]
            ur = u - rx0
            vr = v - ry0
            in_roi = ur >= 0.0 and vr >= 0.0 and ur <= Wr - 1 and vr <= Hr - 1
            ui = int(u + 0.5)
            vi = int(v + 0.5)
            d = obs_depth[vi, ui]
            inside = obs_mask[vi, ui]
            # Outside the mask, a model point is known to be wrong only where the frame sees past
            # it (a reading farther away). A reading at or in front of it may be an occluder (a hand
            # touching the object), and a missing reading is typical right at an occluder's edge:
            # neither may drag the model sideways (it spun the soup can about its axis).
            hidden = not inside and not d > x2 + _OCCLUDER_TOL
            # d(pixel)/dX rows, for the image-space terms
            iz = 1.0 / x2
            a00 = fx * iz
            a02 = -fx * x0 * iz * iz
            a11 = fy * iz
            a12 = -fy * x1 * iz * iz
            if inside and d > 0.0 and abs(x2 - d) < depth_reject:
                # point-to-plane against the observed point of the same pixel
                n0 = R[0, 0] * Nrm[i, 0] + R[0, 1] * Nrm[i, 1] + R[0, 2] * Nrm[i, 2]
                n1 = R[1, 0] * Nrm[i, 0] + R[1, 1] * Nrm[i, 1] + R[1, 2] * Nrm[i, 2]
                n2 = R[2, 0] * Nrm[i, 0] + R[2, 1] * Nrm[i, 1] + R[2, 2] * Nrm[i, 2]
                y0 = (ui - cx) * d / fx
                y1 = (vi - cy) * d / fy
                r = (n0 * (x0 - y0) + n1 * (x1 - y1) + n2 * (x2 - d)) / depth_scale
                _row(J, n0 / depth_scale, n1 / depth_scale, n2 / depth_scale, q0, q1, q2)
                _accumulate(Hd, gd, J, r, wp * _huber(r, 1.0))
                n_in += 1
                if use_photo and in_roi and abs(r) < photo_gate:
                    # only where the geometry already agrees: far from it the intensity
                    # gradient is noise that slows the depth term down
                    rp = ((_bilinear(photo, ur, vr) - mo) * ino - (G[i] - mm) * inm) / photo_scale
                    gx = _bilinear(pgrad[0], ur, vr) * ino / photo_scale
                    gy = _bilinear(pgrad[1], ur, vr) * ino / photo_scale
                    _row(J, gx * a00, gy * a11, gx * a02 + gy * a12, q0, q1, q2)
                    _accumulate(Hp, gp, J, rp, wp * _huber(rp, 1.0))
            if hidden or not in_roi:
                continue
            s = _bilinear(sdf, ur, vr)
            if C[i] or s > 0.0:
                # silhouette: contour points onto the observed boundary, stray points into the mask
                rs = (s + half_px) / sil_scale if C[i] else s / sil_scale
                gx = _bilinear(sgrad[0], ur, vr) / sil_scale
                gy = _bilinear(sgrad[1], ur, vr) / sil_scale
                _row(J, gx * a00, gy * a11, gx * a02 + gy * a12, q0, q1, q2)
                # Only seen surface has a trustworthy outline: the unseen side of a partial model is
                # grown from a sphere prior, so its contour says little about where the object ends.
                ws = W[i]
                if C[i] and ws > 0.0 and not _object_edge(u, v, s, gx, gy, sil_scale, x2, obs_depth):
                    ws = 0.0
                _accumulate(Hs, gs, J, rs, ws * _huber(rs, 1.0))
        Ht = np.empty((6, 6))
        gt = np.empty(6)
        for a in range(6):
            gt[a] = w_depth * gd[a] + w_sil * gs[a]
            for b in range(6):
                Ht[a, b] = w_depth * Hd[a, b] + w_sil * Hs[a, b]
        if use_photo:
            _add_where_weak(Ht, gt, Hp, gp, w_photo, radius, photo_weak)
        # Keypoints after the photometric term: which directions are weak is the geometry's to say.
        for i in range(n_kp):
            x0 = R[0, 0] * kp_obj[i, 0] + R[0, 1] * kp_obj[i, 1] + R[0, 2] * kp_obj[i, 2] + t[0]
            x1 = R[1, 0] * kp_obj[i, 0] + R[1, 1] * kp_obj[i, 1] + R[1, 2] * kp_obj[i, 2] + t[1]
            x2 = R[2, 0] * kp_obj[i, 0] + R[2, 1] * kp_obj[i, 1] + R[2, 2] * kp_obj[i, 2] + t[2]
            e0, e1, e2 = x0 - kp_cam[i, 0], x1 - kp_cam[i, 1], x2 - kp_cam[i, 2]
            if e0 * e0 + e1 * e1 + e2 * e2 > kp_reject * kp_reject:
                continue
            q0, q1, q2 = x0 - pc0, x1 - pc1, x2 - pc2
            wk = w_kp * _huber(math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) / kp_scale, 1.0)
            ik = 1.0 / kp_scale
            _row(J, ik, 0.0, 0.0, q0, q1, q2)
            _accumulate(Ht, gt, J, e0 * ik, wk)
            _row(J, 0.0, ik, 0.0, q0, q1, q2)
            _accumulate(Ht, gt, J, e1 * ik, wk)
            _row(J, 0.0, 0.0, ik, q0, q1, q2)
            _accumulate(Ht, gt, J, e2 * ik, wk)
        dx = _solve6(Ht, gt, damping, floor, radius)
        ok = True
        for a in range(6):
            if not math.isfinite(dx[a]):
                ok = False
        if not ok:
            break
        rho = dx[:3].copy()
        phi = dx[3:].copy()
        nr = math.sqrt(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
        if nr > max_rot:
            phi *= max_rot / nr
        nt = math.sqrt(rho[0] ** 2 + rho[1] ** 2 + rho[2] ** 2)
        if nt > max_trans:
            rho *= max_trans / nt
        Rd = _so3_exp(phi)
        R = Rd @ R
        pc = np.array([pc0, pc1, pc2])
        t = Rd @ (t - pc) + pc + rho
    # One Newton-Schulz step keeps R orthonormal against round-off drift.
    R = 1.5 * R - 0.5 * R @ (R.T @ R)
    for a in range(3):
        for b in range(3):
            T[a, b] = R[a, b]
        T[a, 3] = t[a]
    return n_in


@nb.njit(cache=True)
def _refine_one(n, poses, depth_r, face_r, Kc, K, vertices, faces, face_normals, vphoto, vseen, center,
                obs_depth, obs_mask, photo, pgrad, sdf, sgrad, roi, max_points, steps, params, kp_obj, kp_cam, out,
                inliers):
    h, w = depth_r.shape[1], depth_r.shape[2]
    cap = max_points + 4 * (h + w)
    P = np.empty((cap, 3))
    Nrm = np.empty((cap, 3))
    G = np.empty(cap)
    C = np.empty(cap, np.bool_)
    W = np.empty(cap)
    T = poses[n].copy()
    m = _gather(depth_r[n], face_r[n], Kc[n], T[:3, :3], T[:3, 3], vertices, faces, face_normals, vphoto,
                vseen, max_points, P, Nrm, G, C, W)
    if m < 6:
        return  # nothing rendered (pose off-screen or behind the camera): leave it as it is
    half_px = 0.5 * K[0, 0] / Kc[n, 0, 0]
    inliers[n] = _gn_steps(T, P, Nrm, G, C, W, m, center, K, obs_depth, obs_mask, photo, pgrad, sdf, sgrad,
                           roi[0], roi[1], steps, params, half_px, kp_obj, kp_cam)
    ok = True
    for a in range(4):
        for b in range(4):
            if not math.isfinite(T[a, b]):
                ok = False
    if ok and T[2, 3] > 0.0:
        out[n] = T


@nb.njit(parallel=True, cache=True)
def _refine_parallel(poses, depth_r, face_r, Kc, K, vertices, faces, face_normals, vphoto, vseen, center,
                     obs_depth, obs_mask, photo, pgrad, sdf, sgrad, roi, max_points, steps, params, kp_obj, kp_cam,
                     out, inliers):
    for n in nb.prange(poses.shape[0]):
        _refine_one(n, poses, depth_r, face_r, Kc, K, vertices, faces, face_normals, vphoto, vseen, center,
                    obs_depth, obs_mask, photo, pgrad, sdf, sgrad, roi, max_points, steps, params, kp_obj, kp_cam,
                    out, inliers)


PARALLEL_MIN = 8
"""Batches smaller than this run on one thread: waking a second thread costs more than it saves
(measured on a busy 2-core machine: 16 ms against 0.2 ms for one tracking hypothesis)."""


def _run(kernel, n, *args):
    """Run a ``prange`` kernel, on the calling thread alone when the batch is small.

    One compiled kernel serves both cases (a serial twin would double numba's compile time).
    """
    if n >= PARALLEL_MIN:
        kernel(*args)
        return
    threads = nb.get_num_threads()
    nb.set_num_threads(1)
    try:
        kernel(*args)
    finally:
        nb.set_num_threads(threads)


def refine_batch(poses, depth_r, face_r, Kc, K, vertices, faces, face_normals, vphoto, vseen, center,
                 obs_depth, obs_mask, photo, pgrad, sdf, sgrad, roi, max_points, steps, params, kp_obj=None,
                 kp_cam=None):
    """Gather rendered points per hypothesis and run ``steps`` Gauss-Newton updates on each.

    Args:
        poses: (N, 4, 4) poses the renders were made at.
        depth_r, face_r: (N, h, w) rendered depth (m) and face ids (-1 = empty).
        Kc: (N, 3, 3) crop intrinsics of the renders; K: (3, 3) intrinsics of the frame.
        vertices, faces, face_normals, vphoto: the model (object frame): (V, 3), (F, 3), (F, 3) and
            (V,) vertex values of the photometric channel.
        vseen: (V,) vertex seen fraction (1 - uncertainty), interpolated over faces: residuals on
            unseen surface, whose shape and colour are guesses, are down-weighted (``w_unseen``).
        center: (3,) object-frame centre the rotation updates are taken about.
        obs_depth, obs_mask: (H, W) frame depth and mask.
        photo, pgrad, sdf, sgrad: the ``Observation`` maps (photometric channel and its gradient,
            signed mask distance and its gradient), (h, w) / (2, h, w) over its region ``roi``.
        roi: (2,) frame pixel (x0, y0) of the maps' pixel (0, 0).
        params: (15,) float64 depth_scale, depth_reject, w_depth, sil_scale, w_sil, photo_scale,
            w_photo, damping, max_rot (rad), max_trans (m), photo_gate (in depth scales),
            damping floor (fraction of the mean curvature), object radius (m), photo_weak (see
            ``_add_where_weak``), w_unseen, w_kp, kp_scale (m), kp_reject (m).
        kp_obj, kp_cam: (M, 3) keypoint correspondences (object point, observed camera point) or None.

    Returns:
        ((N, 4, 4) refined poses, (N,) int64 depth inliers of the last step).
    """
    out = poses.copy()
    inliers = np.zeros(len(poses), np.int64)
    none = np.zeros((0, 3))
    kp_obj = none if kp_obj is None else np.ascontiguousarray(kp_obj, np.float64)
    kp_cam = none if kp_cam is None else np.ascontiguousarray(kp_cam, np.float64)
    _run(_refine_parallel, len(poses), poses, depth_r, face_r, Kc, K, vertices, faces, face_normals, vphoto,
         np.ascontiguousarray(vseen, np.float64), center,
         obs_depth, obs_mask, photo, pgrad, sdf, sgrad, np.asarray(roi, np.float64), int(max_points), int(steps),
         params, kp_obj, kp_cam, out, inliers)
    return out, inliers


@nb.njit(cache=True)
def _score_one(n, depth_r, mask_r, rgb_r, unc_r, Kc, K, obs_depth, obs_mask, obs_rgb, mask_area, depth_tol,
               occlusion_aware, out):
    h, w = depth_r.shape[1], depth_r.shape[2]
    Himg, Wimg = obs_depth.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    sx = fx / Kc[n, 0, 0]
    sy = fy / Kc[n, 1, 1]
    ox = cx - Kc[n, 0, 2] * sx
    oy = cy - Kc[n, 1, 2] * sy
    area = sx * sy
    n_r = 0.0
    n_s = 0.0
    n_u = 0.0
    n_ro = 0.0
    n_so = 0.0
    n_in = 0.0
    n_col = 0.0
    # intensity and chromaticity moments of the inliers (a: render, b: frame)
    g_a = 0.0
    g_b = 0.0
    g_aa = 0.0
    g_bb = 0.0
    g_ab = 0.0
    c_a = np.zeros(3)
    c_b = np.zeros(3)
    c_aa = np.zeros(3)
    c_bb = np.zeros(3)
    c_ab = np.zeros(3)
    for v in range(h):
        vi = int(math.floor(v * sy + oy + 0.5))
        for u in range(w):
            if not mask_r[n, v, u]:
                continue
            ui = int(math.floor(u * sx + ox + 0.5))
            inside_img = ui >= 0 and vi >= 0 and ui < Wimg and vi < Himg
            in_mask = inside_img and obs_mask[vi, ui]
            d = obs_depth[vi, ui] if inside_img else 0.0
            if occlusion_aware and not in_mask and d > 0.0 and d < depth_r[n, v, u] - depth_tol:
                continue
            unc = unc_r[n, v, u]
            n_r += 1.0
            if unc:
                n_u += 1.0
            else:
                n_s += 1.0
            if not in_mask:
                continue
            n_ro += 1.0
            if unc:
                continue
            n_so += 1.0
            if d > 0.0:
                if abs(d - depth_r[n, v, u]) >= depth_tol:
                    continue  # the frame shows another surface here: its colour says nothing
                n_in += 1.0
            # Colour counts on depth inliers and on mask pixels without a reading: sensors drop
            # depth at the object's edges, often exactly where a label's border is.
            n_col += 1.0
            a = 0.299 * rgb_r[n, v, u, 0] + 0.587 * rgb_r[n, v, u, 1] + 0.114 * rgb_r[n, v, u, 2]
            b = 0.299 * obs_rgb[vi, ui, 0] + 0.587 * obs_rgb[vi, ui, 1] + 0.114 * obs_rgb[vi, ui, 2]
            g_a += a
            g_b += b
            g_aa += a * a
            g_bb += b * b
            g_ab += a * b
            # chromaticity: shading scales the channels together, their ratios stay
            ra = rgb_r[n, v, u, 0] + rgb_r[n, v, u, 1] + rgb_r[n, v, u, 2] + 3.0
            rb = obs_rgb[vi, ui, 0] + obs_rgb[vi, ui, 1] + obs_rgb[vi, ui, 2] + 3.0
            for c in range(3):
                ca = rgb_r[n, v, u, c] / ra
                cb = obs_rgb[vi, ui, c] / rb
                c_a[c] += ca
                c_b[c] += cb
                c_aa[c] += ca * ca
                c_bb[c] += cb * cb
                c_ab[c] += ca * cb
    union_r = n_r * area + mask_area - n_ro * area
    union_s = n_s * area + mask_area - n_so * area
    out[n, 0] = n_ro * area / union_r if union_r > 0 else 0.0
    out[n, 1] = n_so * area / union_s if union_s > 0 else 0.0
    out[n, 2] = n_u / n_r if n_r > 0 else 1.0
    out[n, 3] = n_in * area / union_s if union_s > 0 else 0.0
    if n_col >= 20:
        va = 0.0
        vb = 0.0
        cab = 0.0
        for c in range(3):
            va += c_aa[c] / n_col - (c_a[c] / n_col) ** 2
            vb += c_bb[c] / n_col - (c_b[c] / n_col) ** 2
            cab += c_ab[c] / n_col - c_a[c] * c_b[c] / (n_col * n_col)
        if va > 1e-8 and vb > 1e-8:
            out[n, 4] = cab / math.sqrt(va * vb)
        va = g_aa / n_col - (g_a / n_col) ** 2
        vb = g_bb / n_col - (g_b / n_col) ** 2
        if va > 1e-6 and vb > 1e-6:
            out[n, 5] = (g_ab / n_col - g_a * g_b / (n_col * n_col)) / math.sqrt(va * vb)
    out[n, 6] = n_in


@nb.njit(parallel=True, cache=True)
def _score_parallel(depth_r, mask_r, rgb_r, unc_r, Kc, K, obs_depth, obs_mask, obs_rgb, mask_area, depth_tol,
                    occlusion_aware, out):
    for n in nb.prange(depth_r.shape[0]):
        _score_one(n, depth_r, mask_r, rgb_r, unc_r, Kc, K, obs_depth, obs_mask, obs_rgb, mask_area, depth_tol,
                   occlusion_aware, out)


def score_batch(depth_r, mask_r, rgb_r, unc_r, Kc, K, obs_depth, obs_mask, obs_rgb, mask_area, depth_tol,
                occlusion_aware):
    """Per-hypothesis agreement of a render with the frame (crop pixels mapped to frame pixels).

    Areas are in frame pixels (a crop pixel stands for ``(frame px / crop px)^2`` of them); observed
    mask pixels outside a crop still count in the unions through ``mask_area``. With
    ``occlusion_aware``, a rendered pixel outside the observed mask whose observed depth lies more
    than ``depth_tol`` in front of the render is hidden by an occluder and leaves every count.

    Returns (N, 7) float64 columns: mask IoU, seen IoU, uncertainty rate, depth-inlier overlap
    (seen depth inliers over the union of the seen render and the observed mask), chromaticity
    correlation and intensity ZNCC on the seen, observed-mask pixels whose depth agrees or is
    missing (0 when fewer than 20 such pixels), depth inliers.
    """
    out = np.zeros((depth_r.shape[0], 7))
    _run(_score_parallel, depth_r.shape[0], depth_r, mask_r, rgb_r, unc_r, Kc, K, obs_depth, obs_mask, obs_rgb,
         float(mask_area), float(depth_tol), bool(occlusion_aware), out)
    return out
