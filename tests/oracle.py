"""A slow, plain-NumPy float64 oracle of the paper's math (Section 3, Algorithms 1 and 2).

Written for obviousness, not speed, and independent of the package's code: it shares no helper
with ``akfs_log``. The fast path must match it (identical decisions, errors within 1e-5).
"""

from __future__ import annotations

from itertools import pairwise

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


def warp_frame(key, cur):
    """Frame ``key``'s gray image warped into frame ``cur``'s view, and the mask it reaches."""
    K_key, K_cur = k_of(key.camera), k_of(cur.camera)
    return warp(gray(key.rgb), key.depth, K_key, key.pose, K_cur, cur.pose, cur.depth.shape)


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
            key = frame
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
        warped, mask = warp_frame(key, frame)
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
                "reference": key.index,
                "error": e,
                "photo": photo,
                "ssim": ssim,
                "threshold": theta,
                "mask_ratio": mask.mean(),
                "reason": reason,
            }
        )
        if selected:
            key = frame
    return out


# --- the offline strategy's costs (akfs_log/selection/offline/), as plainly as possible -------


def pair_cost_map(key, cur, alpha=0.7, beta=0.3):
    """Per-pixel cost of explaining frame ``cur`` from frame ``key`` (both at analysis size), and
    the mask of the pixels ``key`` explains."""
    g_cur = gray(cur.rgb)
    warped, mask = warp_frame(key, cur)
    filled = np.where(mask, warped, g_cur)
    dissimilarity = np.clip((1.0 - ssim_map(g_cur, filled)) / 2.0, 0.0, 1.0)
    return alpha * np.abs(g_cur - warped) + beta * dissimilarity, mask


def better(first, second, uncovered, change=np.inf, hold=0.0, distance=0.0):
    """The mean cost of a frame explained by two keyframes' cost maps ``(cost, mask)``: each pixel
    the lower of the two where both see it, the one that sees it where one does, ``uncovered``
    where neither does; except the changed region (both see the pixel, their costs differ by more
    than ``change``), taken from one keyframe as a whole (the lower sum over it), and ``hold`` x
    ``distance`` (frames to the nearer keyframe) for each pixel held: in that region, or seen by
    a keyframe and still explained at a cost above ``change``."""
    (c1, m1), (c2, m2) = first, second
    per_pixel = np.where(m1 & m2, np.minimum(c1, c2), np.where(m1, c1, np.where(m2, c2, uncovered)))
    changed = m1 & m2 & (np.abs(c1 - c2) > change)
    total = 0.0
    for v in range(per_pixel.shape[0]):
        for u in range(per_pixel.shape[1]):
            if not changed[v, u]:
                total += float(per_pixel[v, u])
    whole = min(float(c1[changed].sum()), float(c2[changed].sum()))
    held = changed | ((m1 | m2) & (per_pixel > change))
    return (total + whole + hold * distance * int(held.sum())) / per_pixel.size


def alone(first, uncovered, change=np.inf, hold=0.0, distance=0.0):
    """The mean cost of a frame explained by one keyframe: its cost where it sees a pixel,
    ``uncovered`` elsewhere; plus ``hold`` x ``distance`` for each pixel it sees but misses by
    more than ``change``."""
    c, m = first
    missed = int((m & (c > change)).sum())
    return (np.where(m, c, uncovered).sum() + hold * distance * missed) / c.size


def band_costs(frames, gap, uncovered=0.25, free=None, grid=1, change=np.inf, hold=0.0, **params):
    """seg[a, s]: summed cost of the frames strictly between keyframes a and a + s, each by
    :func:`better`; head[b]: of the frames before a first keyframe b (b <= gap); tail[a]: of the
    frames after a last keyframe a (inf if more than gap follow).

    A segment (or head, or tail) longer than ``free`` frames (all, by default) is allowed only
    between frames whose positions are multiples of ``grid``: inf otherwise."""
    n = len(frames)
    free = gap if free is None else free
    maps = pair_maps(frames, gap, **params)

    def allowed(length, *ends):
        return length <= free or all(e % grid == 0 for e in ends)

    seg = np.zeros((n, gap + 1))
    for a in range(n):
        for s in range(1, gap + 1):
            b = a + s
            if b < n:
                seg[a, s] = (
                    sum(
                        better(maps[a, i], maps[b, i], uncovered, change, hold, min(i - a, b - i))
                        for i in range(a + 1, b)
                    )
                    if allowed(s, a, b)
                    else np.inf
                )
    head = np.zeros(gap + 1)
    for b in range(min(n, gap + 1)):
        head[b] = (
            sum(alone(maps[b, i], uncovered, change, hold, b - i) for i in range(b))
            if allowed(b, b)
            else np.inf
        )
    tail = np.full(n, np.inf)
    for a in range(n):
        if n - 1 - a <= gap and allowed(n - 1 - a, a):
            tail[a] = sum(
                alone(maps[a, i], uncovered, change, hold, i - a) for i in range(a + 1, n)
            )
    return seg, head, tail


def frame_costs(frames, keyframes, uncovered=0.25, change=np.inf, hold=0.0, **params):
    """Per frame, the cost a plan with these keyframe positions counts for it at the frames' size
    (band_costs' rule): 0 at a keyframe; between keyframes a and b, :func:`better` of the two;
    after the last keyframe, that one alone."""
    out = []
    for i, frame in enumerate(frames):
        before = [k for k in keyframes if k <= i][-1]
        after = [k for k in keyframes if k > i]
        if before == i:
            out.append(0.0)
            continue
        first = pair_cost_map(frames[before], frame, **params)
        if not after:
            out.append(alone(first, uncovered, change, hold, i - before))
            continue
        second = pair_cost_map(frames[after[0]], frame, **params)
        distance = min(i - before, after[0] - i)
        out.append(better(first, second, uncovered, change, hold, distance))
    return np.array(out)


def objective(keyframes, seg, head, tail, gap):
    """Total cost of the dropped frames for a sorted keyframe list (inf if a gap is too long)."""
    if not keyframes or keyframes[0] > gap:
        return np.inf
    total = head[keyframes[0]] + tail[keyframes[-1]]
    for a, b in pairwise(keyframes):
        if b - a > gap:
            return np.inf
        total += seg[a, b - a]
    return total


def best_keyframes(n, seg, head, tail, gap, count=None, price=0.0, first=False):
    """Brute force over every subset: the least cost (+ price per keyframe) with ``count``
    keyframes (any count if None); ``first``: only subsets that hold frame 0."""
    from itertools import combinations

    best = (np.inf, ())
    for k in range(1, n + 1) if count is None else [count]:
        for chosen in combinations(range(n), k):
            if first and chosen[0] != 0:
                continue
            value = objective(list(chosen), seg, head, tail, gap) + price * k
            if (value, programme_order(chosen)) < (best[0], programme_order(best[1])):
                best = (value, chosen)
    return best


def programme_order(chosen):
    """The programme's tie rule as an order on keyframe tuples (least first): the earlier last
    keyframe; then, from the end back, the later keyframe before it, and none before any
    (a plan that starts there beats one that goes on further back)."""
    if not chosen:
        return (np.inf,)
    return (chosen[-1], *(-k for k in reversed(chosen[:-1])))


def laplacian_variance(gray_image):
    """Sharpness of a gray image: the variance of its 4-neighbour Laplacian (the 3x3 kernel
    0 1 0 / 1 -4 1 / 0 1 0), the border mirrored without repeating the edge pixel."""
    g = np.pad(np.asarray(gray_image, np.float64), 1, mode="reflect")
    lap = g[:-2, 1:-1] + g[2:, 1:-1] + g[1:-1, :-2] + g[1:-1, 2:] - 4 * g[1:-1, 1:-1]
    return float(lap.var())


def blur_costs(sharpness, gap, weight):
    """Per frame: ``weight`` times how far its sharpness falls below the median sharpness of the
    frames at most ``gap`` away (itself included); nothing if sharper, if that median is 0 or if
    the weight is not positive."""
    n = len(sharpness)
    costs = []
    for b in range(n):
        window = sorted(float(sharpness[j]) for j in range(n) if abs(j - b) <= gap)
        half = len(window) // 2
        local = window[half] if len(window) % 2 else (window[half - 1] + window[half]) / 2
        cost = 0.0
        if weight > 0 and local > 0 and sharpness[b] < local:
            cost = weight * (1 - sharpness[b] / local)
        costs.append(cost)
    return np.array(costs)


def complete(flags, target, seg, head, tail, gap, moves=True):
    """The programme's completion of a plan to ``target`` keyframes, step by step: toggle the
    frame whose insertion (too few) or removal (too many) leaves the least cost, the earliest on
    a tie, until the count is met or no toggle leaves a finite cost; then, at most 4 x target
    times, move one keyframe: the removal that leaves the least cost, then the best insertion,
    kept only if it lowers the cost by more than 1e-12 (none if not ``moves``)."""
    n = len(flags)
    chosen = {int(k) for k in np.flatnonzero(flags)}

    def cost(keys):
        return objective(sorted(keys), seg, head, tail, gap)

    def best(keys, add):
        options = [c for c in range(n) if (c not in keys) == add and (add or len(keys) > 1)]
        values = [cost(keys ^ {c}) for c in options]
        finite = [(v, c) for v, c in zip(values, options, strict=True) if np.isfinite(v)]
        return min(finite)[1] if finite else -1

    while len(chosen) != target:
        c = best(chosen, len(chosen) < target)
        if c < 0:
            return sorted(chosen)
        chosen ^= {c}
    for _ in range(4 * target if moves else 0):
        out = best(chosen, False)
        if out < 0:
            break
        trial = chosen - {out}
        trial.add(best(trial, True))
        if not cost(trial) < cost(chosen) - 1e-12:
            break
        chosen = trial
    return sorted(chosen)


def plan_frame_costs(maps, n, keyframes, gap, uncovered=0.25, change=np.inf, hold=0.0):
    """Per frame, its cost under a plan with these sorted keyframe positions, from pair maps
    ``maps[key, frame]`` (0 at a keyframe, :func:`better` between two, :func:`alone` after the
    last); None if a gap, or the frames after the last keyframe, pass ``gap``."""
    if keyframes[0] != 0 or n - 1 - keyframes[-1] > gap:
        return None
    if any(b - a > gap for a, b in pairwise(keyframes)):
        return None
    out = np.zeros(n)
    for i in range(n):
        before = [k for k in keyframes if k <= i][-1]
        after = [k for k in keyframes if k > i]
        if before == i:
            continue
        if after:
            distance = min(i - before, after[0] - i)
            out[i] = better(maps[before, i], maps[after[0], i], uncovered, change, hold, distance)
        else:
            out[i] = alone(maps[before, i], uncovered, change, hold, i - before)
    return out


def pair_maps(frames, gap, **params):
    """Every pair cost map ``maps[key, frame]`` of frames at most ``gap`` apart."""
    n = len(frames)
    return {
        (j, i): pair_cost_map(frames[j], frames[i], **params)
        for i in range(n)
        for j in range(max(0, i - gap), min(n, i + gap + 1))
        if i != j
    }


def fewest_keyframes(frames, bound, gap, uncovered=0.25, change=np.inf, hold=0.0):
    """Brute force over every keyframe subset holding frame 0: the fewest keyframes with which
    no frame costs more than ``bound``, and of those the least total cost. Returns the
    keyframes and their per-frame costs."""
    from itertools import combinations

    n = len(frames)
    maps = pair_maps(frames, gap)
    for size in range(1, n + 1):
        best = (np.inf, None, None)
        for rest in combinations(range(1, n), size - 1):
            keyframes = (0, *rest)
            costs = plan_frame_costs(maps, n, keyframes, gap, uncovered, change, hold)
            if costs is not None and costs.max() <= bound and costs.sum() < best[0]:
                best = (costs.sum(), keyframes, costs)
        if best[1] is not None:
            return best[1], best[2]
    raise AssertionError("every frame a keyframe always meets a bound >= 0")


def register_depth(depth, depth_cam, color_cam, T_color_depth):
    """depth_image_proc's register.cpp, vectorised: each valid depth pixel back-projected with
    the depth camera, moved into the colour camera (``T_color_depth``), projected with C++'s
    ``int(x + 0.5)`` (toward zero) and kept where it is the nearest surface of its colour pixel;
    0 where nothing lands."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    points = np.stack(
        [(u - depth_cam.cx) * z / depth_cam.fx, (v - depth_cam.cy) * z / depth_cam.fy, z, 0 * z + 1]
    )
    x, y, zc, _ = T_color_depth @ points
    front = zc > 0
    x, y, zc = x[front], y[front], zc[front]
    uc = np.trunc(color_cam.fx * x / zc + color_cam.cx + 0.5).astype(np.int64)
    vc = np.trunc(color_cam.fy * y / zc + color_cam.cy + 0.5).astype(np.int64)
    inside = (uc >= 0) & (uc < color_cam.width) & (vc >= 0) & (vc < color_cam.height)
    index, zc = vc[inside] * color_cam.width + uc[inside], zc[inside]
    order = np.lexsort((zc, index))  # by pixel, then nearest first
    index, zc = index[order], zc[order]
    first = np.ones(index.size, bool)
    first[1:] = index[1:] != index[:-1]
    out = np.zeros(color_cam.width * color_cam.height)
    out[index[first]] = zc[first]
    return out.reshape(color_cam.height, color_cam.width).astype(np.float32)


def align_depth(depth, depth_cam, color_cam, T_color_depth):
    """librealsense's align.cpp (``align_images`` with ``align_z_to_other``'s transfer), a loop
    over the depth pixels as the C++ is, in float32: the pixel's corners (x - 0.5, y - 0.5) and
    (x + 0.5, y + 0.5) deprojected at its depth (rs2_deproject_pixel_to_point, no distortion),
    transformed (rs2_transform_point_to_point: rotation column-major) and projected
    (rs2_project_point_to_pixel), each ``static_cast<int>(p + 0.5f)``; skipped if x0 < 0, y0 < 0,
    x1 >= width or y1 >= height; the rectangle gets the depth where it is 0 or larger. Two
    changes, as converters/geometry/registration.py documents: a point behind the colour camera is
    skipped (the C++ would divide by a negative z), and the depth written (and z-buffered) is
    the pixel centre's z in the colour camera (the C++ copies the depth camera's)."""
    f = np.float32
    R = np.asarray(T_color_depth, np.float64)[:3, :3]
    rot = [f(v) for v in R.T.ravel()]  # column-major, as rs2_extrinsics holds it
    tr = [f(v) for v in np.asarray(T_color_depth)[:3, 3]]
    dfx, dfy, dcx, dcy = (f(v) for v in (depth_cam.fx, depth_cam.fy, depth_cam.cx, depth_cam.cy))
    cfx, cfy, ccx, ccy = (f(v) for v in (color_cam.fx, color_cam.fy, color_cam.cx, color_cam.cy))
    out = np.zeros((color_cam.height, color_cam.width), np.float32)

    def corner(px, py, z):
        x, y = (px - dcx) / dfx, (py - dcy) / dfy
        p = (z * x, z * y, z)
        o = [rot[k] * p[0] + rot[k + 3] * p[1] + rot[k + 6] * p[2] + tr[k] for k in range(3)]
        if not o[2] > 0:
            return None
        return int(o[0] / o[2] * cfx + ccx + f(0.5)), int(o[1] / o[2] * cfy + ccy + f(0.5))

    def centre_z(px, py, z):
        x, y = (px - dcx) / dfx, (py - dcy) / dfy
        return rot[2] * (z * x) + rot[5] * (z * y) + rot[8] * z + tr[2]

    h, w = depth.shape
    for dy in range(h):
        for dx in range(w):
            z = f(depth[dy, dx])
            if not (np.isfinite(z) and z > 0):
                continue
            a = corner(f(dx) - f(0.5), f(dy) - f(0.5), z)
            b = corner(f(dx) + f(0.5), f(dy) + f(0.5), z)
            zc = centre_z(f(dx), f(dy), z)
            if a is None or b is None or not zc > 0:
                continue
            (x0, y0), (x1, y1) = a, b
            if x0 < 0 or y0 < 0 or x1 >= color_cam.width or y1 >= color_cam.height:
                continue
            for y in range(y0, y1 + 1):
                for x in range(x0, x1 + 1):
                    if out[y, x] == 0 or zc < out[y, x]:
                        out[y, x] = zc
    return out


def align_depth_fast(depth, depth_cam, color_cam, T_color_depth):
    """:func:`align_depth` vectorised for large images (tested equal to the loop): the corners
    as there, in float32, then every rectangle spelled out pixel by pixel (np.repeat) and the
    nearest depth kept per colour pixel by sorting, as :func:`register_depth` keeps it."""
    f = np.float32
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float32)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok].astype(f), v[ok].astype(f), z[ok]
    R = np.asarray(T_color_depth, np.float64)[:3, :3].astype(f)
    tr = np.asarray(T_color_depth, np.float64)[:3, 3].astype(f)
    d, c = depth_cam, color_cam

    def corner(px, py):
        x, y = (px - f(d.cx)) / f(d.fx), (py - f(d.cy)) / f(d.fy)
        p = (z * x, z * y, z)
        o = [R[k, 0] * p[0] + R[k, 1] * p[1] + R[k, 2] * p[2] + tr[k] for k in range(3)]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            cu = np.trunc(o[0] / o[2] * f(c.fx) + f(c.cx) + f(0.5))
            cv = np.trunc(o[1] / o[2] * f(c.fy) + f(c.cy) + f(0.5))
        return cu, cv, o[2] > 0

    x0, y0, front0 = corner(u - f(0.5), v - f(0.5))
    x1, y1, front1 = corner(u + f(0.5), v + f(0.5))
    xc, yc = (u - f(d.cx)) / f(d.fx), (v - f(d.cy)) / f(d.fy)
    zc = R[2, 0] * (z * xc) + R[2, 1] * (z * yc) + R[2, 2] * z + tr[2]  # the centre's, colour z
    keep = front0 & front1 & (zc > 0) & (x0 >= 0) & (y0 >= 0) & (x1 < c.width) & (y1 < c.height)
    x0, y0, x1, y1 = (a[keep].astype(np.int64) for a in (x0, y0, x1, y1))
    z = zc[keep]
    wide, tall = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    n = wide * tall
    owner = np.repeat(np.arange(n.size), n)  # each rectangle's pixels, row by row
    k = np.arange(owner.size) - np.repeat(np.cumsum(n) - n, n)
    xs = x0[owner] + k % np.maximum(wide[owner], 1)
    ys = y0[owner] + k // np.maximum(wide[owner], 1)
    index, zs = ys * c.width + xs, z[owner]
    order = np.lexsort((zs, index))
    index, zs = index[order], zs[order]
    first = np.ones(index.size, bool)
    first[1:] = index[1:] != index[:-1]
    out = np.zeros(c.width * c.height, np.float32)
    out[index[first]] = zs[first]
    return out.reshape(c.height, c.width)
