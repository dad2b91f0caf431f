"""Numba ray caster of the synthetic scenes: a textured room, oriented boxes, spheres and vertical
capsules, Lambertian shading under one directional light.

Rays are cast through pixel centres with the direction ``R @ K^-1 [u, v, 1]`` (not normalised), so
the hit parameter ``t`` of a ray *is* the camera-frame depth ``z``.

Primitive tables (float64 rows; ``obj`` is 0 for static geometry, > 0 for a dynamic object):

* boxes    ``[cx, cy, cz, r00 .. r22 (world-from-box, row-major), hx, hy, hz, tex, tex_size, obj]``
* spheres  ``[cx, cy, cz, radius, tex, tex_size, obj]``
* capsules ``[x, y, z_bottom, z_top, radius, tex, tex_size, obj]`` (vertical axis, world z up)
* room     ``[xmin, ymin, zmin, xmax, ymax, zmax]`` and ``room_tex`` ``[tex, tex_size] x 6 faces``
  (faces -x, +x, -y, +y, -z, +z).

May import sinks, converters and the frame model (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit

BOX_COLS = 18
SPHERE_COLS = 7
CAPSULE_COLS = 8


@njit(cache=True, nogil=True, inline="always")
def _sample(textures, tex, s, t, tex_size):
    """Bilinear, wrapping texture lookup; ``s, t`` in metres, one tile = ``tex_size`` metres."""
    n = textures.shape[1]  # a power of two: wrapping is a bit mask
    m = n - 1
    fs = s / tex_size * n - 0.5
    ft = t / tex_size * n - 0.5
    fi = math.floor(fs)
    fj = math.floor(ft)
    a = fs - fi
    b = ft - fj
    i0 = np.int64(fi) & m
    j0 = np.int64(fj) & m
    i1 = (i0 + 1) & m
    j1 = (j0 + 1) & m
    w00 = (1 - a) * (1 - b)
    w01 = a * (1 - b)
    w10 = (1 - a) * b
    w11 = a * b
    t00, t01 = textures[tex, j0, i0], textures[tex, j0, i1]
    t10, t11 = textures[tex, j1, i0], textures[tex, j1, i1]
    return (
        w00 * t00[0] + w01 * t01[0] + w10 * t10[0] + w11 * t11[0],
        w00 * t00[1] + w01 * t01[1] + w10 * t10[1] + w11 * t11[1],
        w00 * t00[2] + w01 * t01[2] + w10 * t10[2] + w11 * t11[2],
    )


@njit(cache=True, nogil=True, inline="always")
def _plane_coords(axis, a, b, c):
    """The two coordinates of ``(a, b, c)`` that lie in the face whose normal is ``axis``."""
    if axis == 0:
        return b, c
    if axis == 1:
        return a, c
    return a, b


NEAR = 1e-3


@njit(cache=True, nogil=True)
def _box_rects(boxes, R, o, fx, fy, cx, cy, width, height):
    """Pixel rectangle ``[u0, u1, v0, v1]`` that holds each box's projection, widened by one
    pixel: the bounds of the projections of its corners in front of the camera and of the points
    where its edges cross the near plane (the hull of the part of a convex box in front of the
    camera); boxes wholly behind get an empty rectangle."""
    rects = np.empty((boxes.shape[0], 4), np.int64)
    cam = np.empty((8, 3))
    for i in range(boxes.shape[0]):
        b = boxes[i]
        for corner in range(8):
            lx = b[12] * (1.0 if corner & 1 else -1.0)
            ly = b[13] * (1.0 if corner & 2 else -1.0)
            lz = b[14] * (1.0 if corner & 4 else -1.0)
            wx = b[0] + b[3] * lx + b[4] * ly + b[5] * lz - o[0]
            wy = b[1] + b[6] * lx + b[7] * ly + b[8] * lz - o[1]
            wz = b[2] + b[9] * lx + b[10] * ly + b[11] * lz - o[2]
            for k in range(3):  # camera = R^T (world - o)
                cam[corner, k] = R[0, k] * wx + R[1, k] * wy + R[2, k] * wz
        u0, u1, v0, v1 = np.inf, -np.inf, np.inf, -np.inf
        for corner in range(8):
            x, y, z = cam[corner, 0], cam[corner, 1], cam[corner, 2]
            if z > NEAR:
                u, v = fx * x / z + cx, fy * y / z + cy
                u0, u1, v0, v1 = min(u0, u), max(u1, u), min(v0, v), max(v1, v)
            for bit in (1, 2, 4):  # each edge once, from its lower corner
                other = corner | bit
                if other == corner:
                    continue
                za, zb = z, cam[other, 2]
                if (za > NEAR) != (zb > NEAR):
                    a = (NEAR - za) / (zb - za)
                    xe = x + a * (cam[other, 0] - x)
                    ye = y + a * (cam[other, 1] - y)
                    u, v = fx * xe / NEAR + cx, fy * ye / NEAR + cy
                    u0, u1, v0, v1 = min(u0, u), max(u1, u), min(v0, v), max(v1, v)
        if u0 > u1:  # nothing in front of the camera
            rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3] = 1, 0, 1, 0
            continue
        rects[i, 0] = math.floor(max(u0, -2.0)) - 1
        rects[i, 1] = math.ceil(min(u1, width + 1.0)) + 1
        rects[i, 2] = math.floor(max(v0, -2.0)) - 1
        rects[i, 3] = math.ceil(min(v1, height + 1.0)) + 1
    return rects


@njit(cache=True, nogil=True, fastmath=True)
def render(
    R,
    o,
    fx,
    fy,
    cx,
    cy,
    width,
    height,
    room,
    room_tex,
    boxes,
    spheres,
    capsules,
    textures,
    light,
    ambient,
    gain,
    rgb_out,
    depth_out,
    obj_out,
):
    """Render one view into ``rgb_out`` (HxWx3 float32, 0..255 before gain clipping),
    ``depth_out`` (HxW float32, camera z) and ``obj_out`` (HxW int32 object ids)."""
    ox, oy, oz = o[0], o[1], o[2]
    # per-frame constants: the ray origin is the same for every pixel
    nb = boxes.shape[0]
    box_lo = np.empty((nb, 3))
    box_c = np.empty(nb)  # |o - c|^2 - r_bound^2 of each box's bounding sphere
    for i in range(nb):
        b = boxes[i]
        px, py, pz = ox - b[0], oy - b[1], oz - b[2]
        for axis in range(3):
            box_lo[i, axis] = b[3 + axis] * px + b[6 + axis] * py + b[9 + axis] * pz
        box_c[i] = px * px + py * py + pz * pz - (b[12] ** 2 + b[13] ** 2 + b[14] ** 2)
    box_rect = _box_rects(boxes, R, o, fx, fy, cx, cy, width, height)
    ns = spheres.shape[0]
    sph_p = np.empty((ns, 3))
    sph_c = np.empty(ns)
    for i in range(ns):
        s = spheres[i]
        sph_p[i, 0], sph_p[i, 1], sph_p[i, 2] = ox - s[0], oy - s[1], oz - s[2]
        sph_c[i] = sph_p[i, 0] ** 2 + sph_p[i, 1] ** 2 + sph_p[i, 2] ** 2 - s[3] * s[3]
    xcs = (np.arange(width) - cx) / fx
    for v in range(height):
        yc = (v - cy) / fy
        for u in range(width):
            xc = xcs[u]
            dx = R[0, 0] * xc + R[0, 1] * yc + R[0, 2]
            dy = R[1, 0] * xc + R[1, 1] * yc + R[1, 2]
            dz = R[2, 0] * xc + R[2, 1] * yc + R[2, 2]
            dd = dx * dx + dy * dy + dz * dz
            # --- the room: where the ray leaves the box it starts in
            best = np.inf
            face = -1
            for axis in range(3):
                d = dx if axis == 0 else (dy if axis == 1 else dz)
                oo = ox if axis == 0 else (oy if axis == 1 else oz)
                if d > 1e-12:
                    tt = (room[axis + 3] - oo) / d
                    f = 2 * axis + 1
                elif d < -1e-12:
                    tt = (room[axis] - oo) / d
                    f = 2 * axis
                else:
                    continue
                if tt < best:
                    best = tt
                    face = f
            kind = 0  # 0 room, 1 box, 2 sphere, 3 capsule
            which = face
            # --- oriented boxes (bounding-sphere reject, then the slab test in the box frame)
            for i in range(nb):
                if (
                    u < box_rect[i, 0]
                    or u > box_rect[i, 1]
                    or v < box_rect[i, 2]
                    or v > box_rect[i, 3]
                ):
                    continue
                b = boxes[i]
                px, py, pz = ox - b[0], oy - b[1], oz - b[2]
                bb = dx * px + dy * py + dz * pz
                if bb * bb - dd * box_c[i] < 0 or (bb > 0 and box_c[i] > 0):
                    continue
                tnear = -np.inf
                tfar = np.inf
                near_axis = 0
                hit = True
                for axis in range(3):
                    lo = box_lo[i, axis]
                    ld = b[3 + axis] * dx + b[6 + axis] * dy + b[9 + axis] * dz
                    half = b[12 + axis]
                    if abs(ld) < 1e-12:
                        if lo < -half or lo > half:
                            hit = False
                            break
                        continue
                    inv = 1.0 / ld
                    t1 = (-half - lo) * inv
                    t2 = (half - lo) * inv
                    if t1 > t2:
                        t1, t2 = t2, t1
                    if t1 > tnear:
                        tnear = t1
                        near_axis = axis
                    if t2 < tfar:
                        tfar = t2
                if hit and tnear <= tfar and tnear > 1e-6 and tnear < best:
                    best = tnear
                    kind = 1
                    which = i * 3 + near_axis
            # --- spheres
            for i in range(ns):
                bb = 2.0 * (dx * sph_p[i, 0] + dy * sph_p[i, 1] + dz * sph_p[i, 2])
                disc = bb * bb - 4 * dd * sph_c[i]
                if disc >= 0:
                    tt = (-bb - math.sqrt(disc)) / (2 * dd)
                    if tt > 1e-6 and tt < best:
                        best = tt
                        kind = 2
                        which = i
            # --- vertical capsules: a cylinder with hemispherical caps
            for i in range(capsules.shape[0]):
                cap = capsules[i]
                rad = cap[4]
                z_lo = cap[2] + rad
                z_hi = cap[3] - rad
                px, py = ox - cap[0], oy - cap[1]
                a = dx * dx + dy * dy
                if a > 1e-12:
                    bb = 2.0 * (dx * px + dy * py)
                    c = px * px + py * py - rad * rad
                    disc = bb * bb - 4 * a * c
                    if disc >= 0:
                        tt = (-bb - math.sqrt(disc)) / (2 * a)
                        zz = oz + tt * dz
                        if tt > 1e-6 and tt < best and zz >= z_lo and zz <= z_hi:
                            best = tt
                            kind = 3
                            which = i
                for zc in (z_lo, z_hi):
                    pz = oz - zc
                    a3 = dx * dx + dy * dy + dz * dz
                    bb = 2.0 * (dx * px + dy * py + dz * pz)
                    c = px * px + py * py + pz * pz - rad * rad
                    disc = bb * bb - 4 * a3 * c
                    if disc >= 0:
                        tt = (-bb - math.sqrt(disc)) / (2 * a3)
                        zz = oz + tt * dz
                        ok = zz <= z_lo if zc == z_lo else zz >= z_hi
                        if ok and tt > 1e-6 and tt < best:
                            best = tt
                            kind = 3
                            which = i
            # --- shade the nearest hit
            hx, hy, hz = ox + best * dx, oy + best * dy, oz + best * dz
            obj = 0
            if kind == 0:
                axis = which // 2
                sign = 1.0 if which % 2 == 0 else -1.0  # inward normal
                nx = sign if axis == 0 else 0.0
                ny = sign if axis == 1 else 0.0
                nz = sign if axis == 2 else 0.0
                s_, t_ = _plane_coords(axis, hx, hy, hz)
                tex = int(room_tex[which, 0])
                size = room_tex[which, 1]
            elif kind == 1:
                i = which // 3
                axis = which % 3
                b = boxes[i]
                px, py, pz = hx - b[0], hy - b[1], hz - b[2]
                l0 = b[3] * px + b[6] * py + b[9] * pz
                l1 = b[4] * px + b[7] * py + b[10] * pz
                l2 = b[5] * px + b[8] * py + b[11] * pz
                loc = (l0, l1, l2)
                sign = 1.0 if loc[axis] > 0 else -1.0
                nx = sign * b[3 + axis]
                ny = sign * b[6 + axis]
                nz = sign * b[9 + axis]
                s_, t_ = _plane_coords(axis, l0, l1, l2)
                tex = int(b[15])
                size = b[16]
                obj = int(b[17])
            elif kind == 2:
                s = spheres[which]
                px, py, pz = (hx - s[0]) / s[3], (hy - s[1]) / s[3], (hz - s[2]) / s[3]
                nx, ny, nz = px, py, pz
                s_ = math.atan2(py, px) * s[3]
                t_ = math.asin(min(1.0, max(-1.0, pz))) * s[3]
                tex = int(s[4])
                size = s[5]
                obj = int(s[6])
            else:
                cap = capsules[which]
                rad = cap[4]
                px, py = hx - cap[0], hy - cap[1]
                z_lo = cap[2] + rad
                z_hi = cap[3] - rad
                pz = 0.0
                if hz < z_lo:
                    pz = hz - z_lo
                elif hz > z_hi:
                    pz = hz - z_hi
                nrm = math.sqrt(px * px + py * py + pz * pz) + 1e-12
                nx, ny, nz = px / nrm, py / nrm, pz / nrm
                s_ = math.atan2(py, px) * rad
                t_ = hz
                tex = int(cap[5])
                size = cap[6]
                obj = int(cap[7])
            albedo = _sample(textures, tex, s_, t_, size)
            lam = nx * light[0] + ny * light[1] + nz * light[2]
            if lam < 0:
                lam = 0.0
            shade = (ambient + (1.0 - ambient) * lam) * gain
            rgb_out[v, u, 0] = albedo[0] * shade
            rgb_out[v, u, 1] = albedo[1] * shade
            rgb_out[v, u, 2] = albedo[2] * shade
            depth_out[v, u] = best
            obj_out[v, u] = obj
