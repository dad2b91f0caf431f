"""A slow, plain-NumPy float64 oracle of the paper's math (Section 3, Algorithms 1 and 2).

Written for obviousness, not speed, and independent of the package's code: it shares no helper
with ``akfs_log``. The fast path must match it (identical decisions, errors within 1e-5).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter


def gray(rgb):
    rgb = rgb.astype(np.float64)
    return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) / 255.0


def k_of(cam):
    return np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])


def warp(img_k, depth_k, K_k, pose_k, K_t, pose_t, shape_t):
    h, w = depth_k.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth_k.astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = (z > 1e-3) & (z < 1e4)
    u, v, z, src = u[valid], v[valid], z[valid], img_k[valid]
    pts = np.linalg.inv(K_k) @ np.stack([u * z, v * z, z])  # 3 x N in the keyframe camera
    T = np.linalg.inv(pose_t) @ pose_k
    pts = T[:3, :3] @ pts + T[:3, 3:4]
    front = pts[2] > 1e-3
    pts, src = pts[:, front], src[front]
    proj = K_t @ pts
    ut = np.round(proj[0] / proj[2])
    vt = np.round(proj[1] / proj[2])
    ht, wt = shape_t
    inside = (ut >= 0) & (ut < wt) & (vt >= 0) & (vt < ht)
    ut, vt, zt, src = ut[inside].astype(int), vt[inside].astype(int), pts[2, inside], src[inside]
    order = np.lexsort((np.arange(len(zt)), zt))  # nearest first, ties: earliest source pixel
    target = vt[order] * wt + ut[order]
    _, first = np.unique(target, return_index=True)
    chosen = order[first]
    warped = np.zeros(ht * wt)
    mask = np.zeros(ht * wt, bool)
    warped[vt[chosen] * wt + ut[chosen]] = src[chosen]
    mask[vt[chosen] * wt + ut[chosen]] = True
    return warped.reshape(ht, wt), mask.reshape(ht, wt)


def ssim_map(x, y):
    f = lambda a: gaussian_filter(a, sigma=1.5, truncate=3.5, mode="reflect")  # noqa: E731
    mx, my = f(x), f(y)
    vx = f(x * x) - mx * mx
    vy = f(y * y) - my * my
    cxy = f(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))


def errors(cur, warped, mask):
    region = mask if mask.any() else np.ones_like(mask)
    photo = np.abs(cur - warped)[region].mean()
    filled = np.where(mask, warped, cur)
    ssim = 1.0 - ssim_map(cur, filled)[region].mean()
    return photo, ssim


def select(
    frames,
    alpha=0.7,
    beta=0.3,
    window=5,
    k=1.5,
    decay=0.95,
    decay_mode="refractory",
    theta0=0.05,
    theta_init=0.15,
):
    """Returns a list of dicts (one per frame) with the oracle's decision and figures."""
    out = []
    key = None
    history = []
    r = 0.0
    for t, frame in enumerate(frames, start=1):
        g = gray(frame.rgb)
        if t == 1:
            key = (frame, g)
            out.append(
                {
                    "index": frame.index,
                    "keyframe": True,
                    "reference": None,
                    "error": 0.0,
                    "photo": 0.0,
                    "ssim": 0.0,
                    "threshold": np.nan,
                    "mask_ratio": 1.0,
                    "reason": "first",
                }
            )
            continue
        kf, kg = key
        warped, mask = warp(
            kg, kf.depth, k_of(kf.camera), kf.pose, k_of(frame.camera), frame.pose, g.shape
        )
        photo, ssim = errors(g, warped, mask)
        e = alpha * photo + beta * ssim
        history.append(e)
        if len(history) >= window:
            last = np.array(history[-window:])
            theta_a = max(theta0, last.mean() + k * last.std())
        else:
            f = min(t / window, 1.0)
            theta_a = theta0 * f + theta_init * (1 - f)
        theta = max(theta_a, r) if decay_mode == "refractory" else theta_a
        no_overlap = not mask.any()
        selected = no_overlap or e > theta
        if decay_mode == "refractory":
            if selected:
                r = theta / decay
            r = decay * r
        reason = (
            "no-overlap" if no_overlap else ("error>threshold" if selected else "below-threshold")
        )
        out.append(
            {
                "index": frame.index,
                "keyframe": bool(selected),
                "reference": kf.index,
                "error": e,
                "photo": photo,
                "ssim": ssim,
                "threshold": theta,
                "mask_ratio": mask.mean(),
                "reason": reason,
            }
        )
        if selected:
            key = (frame, g)
    return out
