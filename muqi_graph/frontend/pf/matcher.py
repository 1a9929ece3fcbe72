"""Scan matching against a particle's own map and the improved proposal (Grisetti et al. 2007).

Observation model (a likelihood field computed on the fly, as gmapping does): for each beam end
point e, the cells within ``window`` cells of e that are occupied (log-odds > 0) and have free
space 1.5 cells in front of them along the beam (so a beam matches the side of a wall it can
see) are candidates; d is the distance from e to the nearest candidate's mean end point. The
beam's log-likelihood is ``-min(d^2 / (2 sigma^2), cap)`` with ``cap = ((window + 0.5) cell)^2 /
(2 sigma^2)`` (a truncated Gaussian: robust to unexplained beams, cheap: no exp or log).

Scan matcher: hill climbing on (x, y, theta) from the odometry prediction, first with the coarse
window, then with the fine one; each pass tries +-step on every axis and halves the steps when no
move improves, ``refinements`` times. With ``match_prior`` (the default) the objective is the
log-likelihood minus half the Mahalanobis distance from the prediction under the motion model's
covariance, i.e. the mode of the proposal's target: the likelihood alone is flat along a corridor
or drift, and a climb on it wanders along the axis as far as noise in the map lets it.

Proposal: the likelihood and the motion-model Gaussian are evaluated on the 3 x 3 x 3 grid of
poses around the match; their product, normalized, gives the mean and covariance of a Gaussian
that the new pose is drawn from (``laplace``: the covariance from the product's curvature fitted
on the grid instead, which the grid's extent does not truncate), and its sum eta multiplies the
weight (Grisetti 2007, eqs. 9-16); the weight uses ``eta ** weight_gain`` (tempered: beams are
not independent). When too few beams lie near walls (fraction below ``min_match_fraction``) the
motion model is the proposal and the likelihood at the sample the weight.

All randomness comes in as pre-drawn standard normals, so results do not depend on threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from muqi_graph.frontend.pf.grid import TILE, TMASK
from muqi_graph.frontend.pf.motion import (
    motion_gaussian,
    odometry_deltas,
    predict,
    sample_motion_odometry,
    wrap,
)


@njit(cache=True, fastmath=True, error_model="numpy")
def _cell_lo(table, p, tx0, ty0, lo, t_c, jx_c, jy_c, cx, cy):
    """Log-odds of cell (cx, cy); t_c is the tile (jx_c, jy_c) of the beam's centre (fast path)."""
    jx = (cx >> 6) - tx0
    jy = (cy >> 6) - ty0
    if jx == jx_c and jy == jy_c:
        t = t_c
    else:
        if jx < 0 or jy < 0 or jy >= table.shape[1] or jx >= table.shape[2]:
            return -1, 0.0
        t = table[p, jy, jx]
    if t < 0:
        return -1, 0.0
    return t, lo[t, cy & TMASK, cx & TMASK]


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _window_best(lo, mx, my, t, lxc, lyc, ix, iy, ex, ey, dxu, dyu, k, best, window):
    """min(best, k * squared distance (cells) from the end point (ex, ey) to the hit mean of each
    occupied cell within ``window`` cells of cell (ix, iy) that has a free cell 1.5 cells before
    it along the beam (dxu, dyu)); every cell lies in tile t, where (ix, iy) is (lxc, lyc).

    Inlined into :func:`score_pose`, which passes the usual windows as constants: LLVM then unrolls
    loops of known length (docs/speed.md)."""
    for oy in range(-window, window + 1):
        ly = lyc + oy
        for ox in range(-window, window + 1):
            lx = lxc + ox
            if lo[t, ly, lx] <= 0.0:
                continue
            qx = ix + ox + mx[t, ly, lx]
            qy = iy + oy + my[t, ly, lx]
            d2 = ((ex - qx) * (ex - qx) + (ey - qy) * (ey - qy)) * k
            if d2 >= best:
                continue
            fx = int(math.floor(qx - dxu)) - ix + lxc
            fy = int(math.floor(qy - dyu)) - iy + lyc
            if lo[t, fy, fx] >= 0.0:
                continue
            best = d2
    return best


@njit(cache=True, fastmath=True, error_model="numpy")
def score_pose(
    p, x, y, th, bx, by, ux, uy, table, tx0, ty0, lo, mx, my, inv_res, window, k, cap, bound=-np.inf
):
    """(sum of beam log-likelihoods, number of beams near a wall) of pose (x, y, th) in map p.

    bx, by: end points in the robot frame (m); ux, uy: unit beam directions in the robot frame.
    k = cell^2 / (2 sigma^2): converts squared cell distances to log-likelihood.
    bound: every beam adds a term <= 0, so once the partial sum falls below ``bound`` the pose
    cannot score above it: the partial sum (< bound) is returned at once (the hill climber passes
    its current best: a candidate that cannot win is not scored to the end; exact).
    """
    c = math.cos(th)
    s = math.sin(th)
    px = x * inv_res
    py = y * inv_res
    H = table.shape[1]
    W = table.shape[2]
    total = 0.0
    near = 0
    margin = (
        window + 3
    )  # cells of the window plus the free-space check (1.5 cells beyond a cell's mean)
    for b in range(bx.shape[0]):
        ex = px + (c * bx[b] - s * by[b]) * inv_res
        ey = py + (s * bx[b] + c * by[b]) * inv_res
        dxu = 1.5 * (c * ux[b] - s * uy[b])
        dyu = 1.5 * (s * ux[b] + c * uy[b])
        ix = int(math.floor(ex))
        iy = int(math.floor(ey))
        jx_c = (ix >> 6) - tx0
        jy_c = (iy >> 6) - ty0
        t_c = -1
        if jx_c >= 0 and jy_c >= 0 and jy_c < H and jx_c < W:
            t_c = table[p, jy_c, jx_c]
        best = cap
        lxc = ix & TMASK
        lyc = iy & TMASK
        if (
            t_c >= 0
            and lxc >= margin
            and lyc >= margin
            and lxc < TILE - margin
            and lyc < TILE - margin
        ):
            # fast path: the window and the free-space checks lie inside the centre tile
            if window == 1:
                best = _window_best(lo, mx, my, t_c, lxc, lyc, ix, iy, ex, ey, dxu, dyu, k, best, 1)
            elif window == 2:
                best = _window_best(lo, mx, my, t_c, lxc, lyc, ix, iy, ex, ey, dxu, dyu, k, best, 2)
            else:
                best = _window_best(
                    lo, mx, my, t_c, lxc, lyc, ix, iy, ex, ey, dxu, dyu, k, best, window
                )
            total -= best
            if best < cap:
                near += 1
            if total < bound:
                return total, near
            continue
        for oy in range(-window, window + 1):
            cy = iy + oy
            for ox in range(-window, window + 1):
                cx = ix + ox
                t, cell_lo = _cell_lo(table, p, tx0, ty0, lo, t_c, jx_c, jy_c, cx, cy)
                if t < 0 or cell_lo <= 0.0:
                    continue
                ly = cy & TMASK
                lx = cx & TMASK
                qx = cx + mx[t, ly, lx]
                qy = cy + my[t, ly, lx]
                d2 = ((ex - qx) * (ex - qx) + (ey - qy) * (ey - qy)) * k
                if d2 >= best:
                    continue
                fx = int(math.floor(qx - dxu))
                fy = int(math.floor(qy - dyu))
                ft, fl = _cell_lo(table, p, tx0, ty0, lo, t_c, jx_c, jy_c, fx, fy)
                if ft < 0 or fl >= 0.0:
                    continue
                best = d2
        total -= best
        if best < cap:
            near += 1
        if total < bound:
            return total, near
    return total, near


@njit(cache=True, fastmath=True, error_model="numpy")
def prior_penalty(x, y, th, qx, qy, qt, Si):
    """1/2 Mahalanobis distance of (x, y, th) from the prediction (qx, qy, qt) under the inverse
    motion covariance Si (3, 3); 0 everywhere when Si is zero (no prior)."""
    ex = x - qx
    ey = y - qy
    et = wrap(th - qt)
    return 0.5 * (
        ex * (Si[0, 0] * ex + Si[0, 1] * ey + Si[0, 2] * et)
        + ey * (Si[1, 0] * ex + Si[1, 1] * ey + Si[1, 2] * et)
        + et * (Si[2, 0] * ex + Si[2, 1] * ey + Si[2, 2] * et)
    )


@njit(cache=True, fastmath=True, error_model="numpy")
def _climb(
    p,
    x,
    y,
    th,
    best,
    bll,
    near,
    bx,
    by,
    ux,
    uy,
    table,
    tx0,
    ty0,
    lo,
    mx,
    my,
    inv_res,
    window,
    k,
    cap,
    sl,
    sa,
    levels,
    scale,
    qx,
    qy,
    qt,
    Si,
):
    """``levels`` step levels of the pattern search from (x, y, th) whose objective is ``best`` and
    log-likelihood ``bll`` (see :func:`hill_climb_prior`); returns
    (x, y, th, best, bll, near, sl, sa) with the steps of the next level."""
    r = 0
    it = 0
    last = -1  # the move that undoes the last accepted one is not tried
    while r < levels and it < 60:
        it += 1
        improved = False
        for m in range(6):
            if m == last:
                continue
            nx = x
            ny = y
            nt = th
            if m == 0:
                nx += sl
            elif m == 1:
                nx -= sl
            elif m == 2:
                ny += sl
            elif m == 3:
                ny -= sl
            elif m == 4:
                nt += sa
            else:
                nt -= sa
            pen = prior_penalty(nx, ny, nt, qx, qy, qt, Si)
            # objective = scale * ll - pen > best  <=>  ll > (best + pen) / scale (the exact early
            # exit)
            ll, nn = score_pose(
                p,
                nx,
                ny,
                nt,
                bx,
                by,
                ux,
                uy,
                table,
                tx0,
                ty0,
                lo,
                mx,
                my,
                inv_res,
                window,
                k,
                cap,
                (best + pen) / scale,
            )
            sc = scale * ll - pen
            if sc > best:
                best = sc
                bll = ll
                near = nn
                x = nx
                y = ny
                th = nt
                improved = True
                last = m ^ 1
        if not improved:
            sl *= 0.5
            sa *= 0.5
            r += 1
            last = -1
    return x, y, th, best, bll, near, sl, sa


@njit(cache=True, fastmath=True, error_model="numpy")
def hill_climb_prior(
    p,
    x,
    y,
    th,
    bx,
    by,
    ux,
    uy,
    bxh,
    byh,
    uxh,
    uyh,
    table,
    tx0,
    ty0,
    lo,
    mx,
    my,
    inv_res,
    window,
    k,
    cap,
    step_l,
    step_a,
    refinements,
    fine_levels,
    qx,
    qy,
    qt,
    Si,
):
    """First-improvement pattern search: try +-step on x, y, theta, move at once when the objective
    improves; after a sweep without improvement halve the steps (``refinements`` times).

    Objective: the beams' log-likelihood minus the motion prior's penalty
    :func:`prior_penalty` around the prediction (qx, qy, qt) with inverse covariance Si (the mode
    of the target of the improved proposal, likelihood times motion model: along a direction the
    scan cannot fix, e.g. the axis of a featureless drift, the match stays at the prediction
    instead of wandering off while the likelihood does not change). Si = 0: the likelihood alone.

    The first ``refinements - fine_levels`` step levels score the beam subset (bxh, byh, uxh, uyh)
    (the large steps only need the rough shape of the score; its log-likelihood is scaled by the
    ratio of the beam counts), the last ``fine_levels`` ones all beams (bx, by, ux, uy); the
    returned score (log-likelihood, no penalty) and near count are those of all beams.
    """
    sl = step_l
    sa = step_a
    n_sub = refinements - fine_levels
    if n_sub > 0:
        scale = bx.shape[0] / max(bxh.shape[0], 1)
        ll, near = score_pose(
            p, x, y, th, bxh, byh, uxh, uyh, table, tx0, ty0, lo, mx, my, inv_res, window, k, cap
        )
        best = scale * ll - prior_penalty(x, y, th, qx, qy, qt, Si)
        x, y, th, best, ll, near, sl, sa = _climb(
            p,
            x,
            y,
            th,
            best,
            ll,
            near,
            bxh,
            byh,
            uxh,
            uyh,
            table,
            tx0,
            ty0,
            lo,
            mx,
            my,
            inv_res,
            window,
            k,
            cap,
            sl,
            sa,
            n_sub,
            scale,
            qx,
            qy,
            qt,
            Si,
        )
    ll, near = score_pose(
        p, x, y, th, bx, by, ux, uy, table, tx0, ty0, lo, mx, my, inv_res, window, k, cap
    )
    levels = refinements - max(n_sub, 0)
    if levels > 0:
        best = ll - prior_penalty(x, y, th, qx, qy, qt, Si)
        x, y, th, best, ll, near, sl, sa = _climb(
            p,
            x,
            y,
            th,
            best,
            ll,
            near,
            bx,
            by,
            ux,
            uy,
            table,
            tx0,
            ty0,
            lo,
            mx,
            my,
            inv_res,
            window,
            k,
            cap,
            sl,
            sa,
            levels,
            1.0,
            qx,
            qy,
            qt,
            Si,
        )
    return x, y, th, ll, near


@njit(cache=True, fastmath=True, error_model="numpy")
def hill_climb(
    p,
    x,
    y,
    th,
    bx,
    by,
    ux,
    uy,
    bxh,
    byh,
    uxh,
    uyh,
    table,
    tx0,
    ty0,
    lo,
    mx,
    my,
    inv_res,
    window,
    k,
    cap,
    step_l,
    step_a,
    refinements,
    fine_levels,
):
    """:func:`hill_climb_prior` on the likelihood alone (no motion prior)."""
    return hill_climb_prior(
        p,
        x,
        y,
        th,
        bx,
        by,
        ux,
        uy,
        bxh,
        byh,
        uxh,
        uyh,
        table,
        tx0,
        ty0,
        lo,
        mx,
        my,
        inv_res,
        window,
        k,
        cap,
        step_l,
        step_a,
        refinements,
        fine_levels,
        x,
        y,
        th,
        np.zeros((3, 3)),
    )


@njit(cache=True)
def _chol3(S):
    L = np.zeros((3, 3))
    for i in range(3):
        for j in range(i + 1):
            v = S[i, j]
            for q in range(j):
                v -= L[i, q] * L[j, q]
            if i == j:
                L[i, i] = math.sqrt(v) if v > 1e-18 else 1e-9
            else:
                L[i, j] = v / L[j, j]
    return L


@njit(cache=True)
def _quadratic_fit_matrix():
    """(10, 27) least-squares operator: values on the 3 x 3 x 3 grid of offsets (ix, iy, it) in
    {-1, 0, 1} (the order of :func:`propose`'s loops) -> coefficients of c + g . v +
    sum_i q_ii v_i^2 + q_01 v0 v1 + q_02 v0 v2 + q_12 v1 v2 (grid units)."""
    A = np.empty((27, 10))
    j = 0
    for ix in range(-1, 2):
        for iy in range(-1, 2):
            for it in range(-1, 2):
                v0 = float(ix)
                v1 = float(iy)
                v2 = float(it)
                A[j, 0] = 1.0
                A[j, 1] = v0
                A[j, 2] = v1
                A[j, 3] = v2
                A[j, 4] = v0 * v0
                A[j, 5] = v1 * v1
                A[j, 6] = v2 * v2
                A[j, 7] = v0 * v1
                A[j, 8] = v0 * v2
                A[j, 9] = v1 * v2
                j += 1
    return np.linalg.solve(A.T @ A, A.T)


@njit(cache=True, fastmath=True, error_model="numpy")
def _grid_hessian(a, fit, dl, da):
    """Negative Hessian (3, 3) of the values ``a`` (27,) on the proposal grid (spacing dl m,
    da rad), by a least-squares quadratic fit; (x, y, theta) units m and rad."""
    q = fit @ a
    H = np.empty((3, 3))
    H[0, 0] = -2.0 * q[4]
    H[1, 1] = -2.0 * q[5]
    H[2, 2] = -2.0 * q[6]
    H[0, 1] = H[1, 0] = -q[7]
    H[0, 2] = H[2, 0] = -q[8]
    H[1, 2] = H[2, 1] = -q[9]
    s = np.array([1.0 / dl, 1.0 / dl, 1.0 / da])
    for i in range(3):
        for j in range(3):
            H[i, j] *= s[i] * s[j]
    return H


@njit(cache=True, fastmath=True, error_model="numpy")
def _laplace_covariance(a, fit, dl, da, Si):
    """Covariance (3, 3) of the proposal from the target's values ``a`` (27,) on the grid
    (log-likelihood minus half the motion model's Mahalanobis distance): the likelihood's
    information (the fitted curvature less the motion model's ``Si``, its negative directions
    clipped to zero: a likelihood never adds uncertainty) plus ``Si``, inverted."""
    Hl = _grid_hessian(a, fit, dl, da) - Si
    Hl = 0.5 * (Hl + Hl.T)
    ev, V = np.linalg.eigh(Hl)
    for i in range(3):
        if ev[i] < 0.0:
            ev[i] = 0.0
    Lam = (V * ev) @ V.T + Si
    return np.linalg.inv(0.5 * (Lam + Lam.T))


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def propose(
    poses,
    o0,
    o1,
    bx,
    by,
    ux,
    uy,
    bxc,
    byc,
    uxc,
    uyc,
    table,
    tx0,
    ty0,
    lo,
    mx,
    my,
    inv_res,
    window,
    coarse_window,
    k,
    cap,
    cap_coarse,
    step_l,
    step_a,
    refinements,
    fine_levels,
    min_near,
    coarse_skip,
    alphas,
    min_trans_std,
    min_rot_std,
    dl,
    da,
    min_std_l,
    min_std_a,
    gain,
    z,
    out_poses,
    out_logw,
    out_matched,
    out_match,
    match_prior=False,
    laplace=False,
    out_near=None,
):
    """New pose and log-weight increment of every particle (parallel over particles).

    poses (P, 3): poses at the last update; o0, o1: odometry at the last update and now;
    (bx, by, ux, uy): fine beams, (bxc, byc, uxc, uyc): coarse beams; z (P, 6) standard normals.
    match_prior: the scan matcher maximizes likelihood times motion model
    (:func:`hill_climb_prior`), else the likelihood alone.
    laplace: the proposal's covariance is the inverse of the target's information (the
    likelihood's curvature on the 3 x 3 x 3 grid, :func:`_grid_hessian`, plus the motion model's),
    so a direction the scan fixes poorly spreads towards the motion model's width; else the grid's
    weighted covariance (truncated by the grid's extent, one spacing each way).
    out_near (P,) int64 or None: each particle's number of fine beams near a wall at its match.
    """
    P = poses.shape[0]
    rot1, trans, rot2 = odometry_deltas(o0[0], o0[1], o0[2], o1[0], o1[1], o1[2])
    fit = _quadratic_fit_matrix()
    for p in prange(P):
        x0 = poses[p, 0]
        y0 = poses[p, 1]
        t0 = poses[p, 2]
        px, py, pt = predict(x0, y0, t0, rot1, trans, rot2)
        S = motion_gaussian(
            t0,
            rot1,
            trans,
            rot2,
            alphas[0],
            alphas[1],
            alphas[2],
            alphas[3],
            min_trans_std,
            min_rot_std,
        )
        # inverse of the motion covariance (3x3, symmetric positive definite)
        Si = np.linalg.inv(S)
        # the coarse beam set's log-likelihood stands for the fine one's: scaled by the count ratio
        ratio = bx.shape[0] / max(bxc.shape[0], 1)
        Sm = Si if match_prior else np.zeros((3, 3))
        # coarse pass (wider window, fewer beams) only when the prediction is far from the walls
        cx, cy, ct = px, py, pt
        _, near0 = score_pose(
            p, px, py, pt, bx, by, ux, uy, table, tx0, ty0, lo, mx, my, inv_res, window, k, cap
        )
        if near0 < coarse_skip * bx.shape[0]:
            cx, cy, ct, _, _ = hill_climb_prior(
                p,
                px,
                py,
                pt,
                bxc,
                byc,
                uxc,
                uyc,
                bxc,
                byc,
                uxc,
                uyc,
                table,
                tx0,
                ty0,
                lo,
                mx,
                my,
                inv_res,
                coarse_window,
                k,
                cap_coarse,
                2.0 * step_l,
                2.0 * step_a,
                2,
                2,
                px,
                py,
                pt,
                Sm / ratio,
            )
        mxp, myp, mtp, sc, near = hill_climb_prior(
            p,
            cx,
            cy,
            ct,
            bx,
            by,
            ux,
            uy,
            bxc,
            byc,
            uxc,
            uyc,
            table,
            tx0,
            ty0,
            lo,
            mx,
            my,
            inv_res,
            window,
            k,
            cap,
            0.5 * step_l,
            0.5 * step_a,
            refinements,
            fine_levels,
            px,
            py,
            pt,
            Sm,
        )
        out_match[p, 0] = mxp
        if out_near is not None:
            out_near[p] = near
        out_match[p, 1] = myp
        out_match[p, 2] = mtp
        if near >= min_near:
            out_matched[p] = True
            # the proposal grid is scored with the coarse beam set, scaled to the fine one
            a = np.empty(27)
            pts = np.empty((27, 3))
            j = 0
            for ix in range(-1, 2):
                for iy in range(-1, 2):
                    for it in range(-1, 2):
                        qx = mxp + ix * dl
                        qy = myp + iy * dl
                        qt = mtp + it * da
                        ll, _ = score_pose(
                            p,
                            qx,
                            qy,
                            qt,
                            bxc,
                            byc,
                            uxc,
                            uyc,
                            table,
                            tx0,
                            ty0,
                            lo,
                            mx,
                            my,
                            inv_res,
                            window,
                            k,
                            cap,
                        )
                        ll *= ratio
                        ex = qx - px
                        ey = qy - py
                        et = wrap(qt - pt)
                        md = (
                            ex * (Si[0, 0] * ex + Si[0, 1] * ey + Si[0, 2] * et)
                            + ey * (Si[1, 0] * ex + Si[1, 1] * ey + Si[1, 2] * et)
                            + et * (Si[2, 0] * ex + Si[2, 1] * ey + Si[2, 2] * et)
                        )
                        a[j] = ll - 0.5 * md
                        pts[j, 0] = qx
                        pts[j, 1] = qy
                        pts[j, 2] = qt
                        j += 1
            amax = a.max()
            w = np.exp(a - amax)
            eta = w.sum()
            mu = np.zeros(3)
            for j in range(27):
                mu[0] += w[j] * pts[j, 0]
                mu[1] += w[j] * pts[j, 1]
                mu[2] += w[j] * (pts[j, 2] - mtp)
            mu /= eta
            mu[2] += mtp
            C = np.zeros((3, 3))
            for j in range(27):
                d0 = pts[j, 0] - mu[0]
                d1 = pts[j, 1] - mu[1]
                d2 = wrap(pts[j, 2] - mu[2])
                C[0, 0] += w[j] * d0 * d0
                C[0, 1] += w[j] * d0 * d1
                C[0, 2] += w[j] * d0 * d2
                C[1, 1] += w[j] * d1 * d1
                C[1, 2] += w[j] * d1 * d2
                C[2, 2] += w[j] * d2 * d2
            C /= eta
            C[1, 0] = C[0, 1]
            C[2, 0] = C[0, 2]
            C[2, 1] = C[1, 2]
            if laplace:
                C = _laplace_covariance(a, fit, dl, da, Si)
            C[0, 0] += min_std_l * min_std_l
            C[1, 1] += min_std_l * min_std_l
            C[2, 2] += min_std_a * min_std_a
            L = _chol3(C)
            out_poses[p, 0] = mu[0] + L[0, 0] * z[p, 0]
            out_poses[p, 1] = mu[1] + L[1, 0] * z[p, 0] + L[1, 1] * z[p, 1]
            out_poses[p, 2] = wrap(
                mu[2] + L[2, 0] * z[p, 0] + L[2, 1] * z[p, 1] + L[2, 2] * z[p, 2]
            )
            # log eta, up to a constant shared by all particles (grid volume, Gaussian normalizer)
            out_logw[p] = gain * (amax + math.log(eta) - 0.5 * math.log(np.linalg.det(S)))
        else:
            out_matched[p] = False
            sx, sy, st = sample_motion_odometry(
                x0,
                y0,
                t0,
                rot1,
                trans,
                rot2,
                alphas[0],
                alphas[1],
                alphas[2],
                alphas[3],
                min_trans_std,
                min_rot_std,
                z[p, 3],
                z[p, 4],
                z[p, 5],
            )
            out_poses[p, 0] = sx
            out_poses[p, 1] = sy
            out_poses[p, 2] = st
            ll, _ = score_pose(
                p, sx, sy, st, bx, by, ux, uy, table, tx0, ty0, lo, mx, my, inv_res, window, k, cap
            )
            out_logw[p] = gain * ll


@njit(cache=True, fastmath=True, error_model="numpy")
def match_one(
    p,
    px,
    py,
    pt,
    bx,
    by,
    ux,
    uy,
    bxc,
    byc,
    uxc,
    uyc,
    table,
    tx0,
    ty0,
    lo,
    mx,
    my,
    inv_res,
    window,
    coarse_window,
    k,
    cap,
    cap_coarse,
    step_l,
    step_a,
    refinements,
    fine_levels,
    coarse_skip,
):
    """The scan matcher of :func:`propose` for one particle: (x, y, theta, score, near)."""
    cx, cy, ct = px, py, pt
    _, near0 = score_pose(
        p, px, py, pt, bx, by, ux, uy, table, tx0, ty0, lo, mx, my, inv_res, window, k, cap
    )
    if near0 < coarse_skip * bx.shape[0]:
        cx, cy, ct, _, _ = hill_climb(
            p,
            px,
            py,
            pt,
            bxc,
            byc,
            uxc,
            uyc,
            bxc,
            byc,
            uxc,
            uyc,
            table,
            tx0,
            ty0,
            lo,
            mx,
            my,
            inv_res,
            coarse_window,
            k,
            cap_coarse,
            2.0 * step_l,
            2.0 * step_a,
            2,
            2,
        )
    return hill_climb(
        p,
        cx,
        cy,
        ct,
        bx,
        by,
        ux,
        uy,
        bxc,
        byc,
        uxc,
        uyc,
        table,
        tx0,
        ty0,
        lo,
        mx,
        my,
        inv_res,
        window,
        k,
        cap,
        0.5 * step_l,
        0.5 * step_a,
        refinements,
        fine_levels,
    )
