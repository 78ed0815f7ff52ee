"""The renderer's compiled inner loop: intersect, texture, light and resolve one frame.

Compiled with numba (``cache=True``: once per install, then loaded from
``__pycache__``), run tile by tile in parallel. Every pixel is computed from its
own samples only, in float64 and without fast-math, so a frame is the same bytes
whatever the number of threads. :mod:`locbench.datasets.synthetic.render` holds
the data (rays per camera, boxes, atlas) and documents the conventions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

SKY, GROUND, CEILING = -1, -2, -3  # hit codes below zero; >= 0 is a box index
# For a face on axis a: the world axis along texture columns (u) and rows (v); whether u
# runs against its axis (so that a face reads left to right from outside).
U_AXIS = np.array([1, 0, 0], np.int64)
V_AXIS = np.array([2, 2, 1], np.int64)
FLIP_U = np.array([True, False, False, True, False, False])
# A pixel spanning this many texels or more (the sky's azimuth seam) is textured per sample.
UNIFORM_SPAN = 64.0


@njit(cache=True, inline="always")
def _bilinear(atlas_data, level_base, level_width, x0, y0, w, h, tu, tv, level, rgb, weight):
    """Add ``weight`` times the bilinear RGB at ``level`` of one texture into ``rgb``."""
    scale = 1.0 / (1 << level)
    bx, by = x0 >> level, y0 >> level
    w_max = max(w >> level, 1) - 1
    h_max = max(h >> level, 1) - 1
    fu = tu * scale - 0.5
    fv = tv * scale - 0.5
    fiu, fiv = math.floor(fu), math.floor(fv)
    au, av = fu - fiu, fv - fiv
    iu, iv = int(fiu), int(fiv)
    # Clamp inside the texture; its border in the atlas replicates the edge as well.
    u0 = min(max(iu, 0), w_max) + bx
    u1 = min(max(iu + 1, 0), w_max) + bx
    stride = level_width[level]
    base = level_base[level]
    r0 = (min(max(iv, 0), h_max) + by) * stride + base
    r1 = (min(max(iv + 1, 0), h_max) + by) * stride + base
    q00, q01 = np.int64(atlas_data[r0 + u0]), np.int64(atlas_data[r0 + u1])
    q10, q11 = np.int64(atlas_data[r1 + u0]), np.int64(atlas_data[r1 + u1])
    for c in range(3):
        shift = 8 * c
        c00 = float((q00 >> shift) & 255)
        c01 = float((q01 >> shift) & 255)
        c10 = float((q10 >> shift) & 255)
        c11 = float((q11 >> shift) & 255)
        top = c00 + au * (c01 - c00)
        bottom = c10 + au * (c11 - c10)
        rgb[c] += weight * (top + av * (bottom - top))


@njit(cache=True, inline="always")
def _fetch(atlas, tex, tu, tv, lod, rgb):
    """Trilinear lookup of texture ``tex`` at level-0 texel (tu, tv) into ``rgb`` (0-255)."""
    atlas_data, level_base, level_width, ax0, ay0, aw, ah = atlas
    levels = len(level_base)
    lod = min(max(lod, 0.0), levels - 1.001)
    level = int(lod)
    frac = lod - level
    rgb[0] = rgb[1] = rgb[2] = 0.0
    x0, y0, w, h = ax0[tex], ay0[tex], aw[tex], ah[tex]
    _bilinear(atlas_data, level_base, level_width, x0, y0, w, h, tu, tv, level, rgb, 1.0 - frac)
    _bilinear(atlas_data, level_base, level_width, x0, y0, w, h, tu, tv, level + 1, rgb, frac)


@njit(cache=True, inline="always")
def _footprint(t, texels_per_m2, cos):
    """``2 ** (2 * (lod - log2 spacing))`` of a sample: its footprint in texels squared
    per rad squared, widened by 1/sqrt(cos) at grazing angles; kept as a product so that
    a pixel takes one log2 for all its samples."""
    t = max(t, 1e-6)
    return t * t * texels_per_m2 / max(abs(cos), 0.02)


@njit(cache=True, parallel=True, error_model="numpy")
def render_tiles(
    rays,  # (3, M) float32 camera-frame rays, tile-major (see RayLayout)
    valid,  # (M,) bool
    log2_spacing,  # (M,) float32
    tile_planes,  # (T, 4, 3) float64 world-frame normals of the tiles' bounding planes
    tile_slack,  # (T, 4) float64
    tile_active,  # (T,) bool
    rotation,  # (3, 3) float64 cam_from_world rotation
    origin,  # (3,) float64 camera centre, world frame
    lo,  # (B, 3) float64 box corners; all box arrays sorted front to back
    hi,
    nearest,  # (B,) float64 distance from the camera to each sorted box
    face_tex,  # (B, 6) int32
    emissive,  # (B, 3) float64, NaN for textured boxes
    box_tag,  # (B,) int64
    planes,  # (2, 7) float64 ground, ceiling: present, height, tex, origin x, y, size x, y
    sky_tex,
    atlas,  # (data, level_base, level_width, x0, y0, width, height)
    light_table,  # (9, 3) float64: box faces -x..+z, ground, ceiling, sky
    fog_m,
    fog_rgb,  # (3,) float64
    supersample,
    tile,
    tiles_x,
    width,
    height,
    image,  # out (H, W, 3) float32
    tag_counts,  # out (T, n_tags) int64: valid samples hitting a box of each tag
):
    """Render one frame into ``image``; every argument is documented at its line."""
    s2 = supersample * supersample
    per_tile = tile * tile
    tile_samples = s2 * per_tile
    n_tiles = len(tile_active)
    n_boxes = len(lo)
    log2_s = math.log2(supersample)
    aw, ah = atlas[5], atlas[6]
    for ti in prange(n_tiles):
        if not tile_active[ti]:
            continue
        # Boxes a tile may see: not entirely outside one of its four planes. max over the
        # corners of n . v is bounded by n . centre + |n| . half-extent (conservative).
        cand = np.empty(n_boxes, np.int64)
        n_cand = 0
        for j in range(n_boxes):
            outside = False
            far = 0.0
            for c in range(3):
                a = abs(lo[j, c] - origin[c])
                b = abs(hi[j, c] - origin[c])
                far += max(a, b) ** 2
            far = math.sqrt(far)
            for p in range(4):
                f = 0.0
                for c in range(3):
                    n = tile_planes[ti, p, c]
                    centre = 0.5 * (lo[j, c] + hi[j, c]) - origin[c]
                    f += n * centre + abs(n) * 0.5 * (hi[j, c] - lo[j, c])
                if f + tile_slack[ti, p] * far < 0.0:
                    outside = True
                    break
            if not outside:
                cand[n_cand] = j
                n_cand += 1
        hit = np.empty(tile_samples, np.int64)
        face = np.empty(tile_samples, np.int64)
        t_hit = np.empty(tile_samples, np.float64)
        dirs = np.empty((tile_samples, 3), np.float64)
        start = ti * tile_samples
        for k in range(tile_samples):
            m = start + k
            if not valid[m]:
                hit[k] = SKY
                face[k] = -1  # marks an invalid sample
                continue
            for c in range(3):  # world ray d = R^T d_cam
                dirs[k, c] = (
                    rotation[0, c] * rays[0, m]
                    + rotation[1, c] * rays[1, m]
                    + rotation[2, c] * rays[2, m]
                )
            best = math.inf
            code = SKY
            for q in range(2):
                if planes[q, 0] > 0:
                    t = (planes[q, 1] - origin[2]) / dirs[k, 2]
                    if t > 0 and t < best:
                        best = t
                        code = GROUND if q == 0 else CEILING
            best_face = 0
            d0, d1, d2 = dirs[k, 0], dirs[k, 1], dirs[k, 2]
            i0, i1, i2 = 1.0 / d0, 1.0 / d1, 1.0 / d2
            for ci in range(n_cand):
                j = cand[ci]
                if nearest[j] >= best:  # sorted front to back: nothing further can be nearer
                    break
                t1, t2 = (lo[j, 0] - origin[0]) * i0, (hi[j, 0] - origin[0]) * i0
                e0, x0 = min(t1, t2), max(t1, t2)
                t1, t2 = (lo[j, 1] - origin[1]) * i1, (hi[j, 1] - origin[1]) * i1
                e1, x1 = min(t1, t2), max(t1, t2)
                t1, t2 = (lo[j, 2] - origin[2]) * i2, (hi[j, 2] - origin[2]) * i2
                e2, x2 = min(t1, t2), max(t1, t2)
                t_near = max(e0, e1, e2)
                t_far = min(x0, x1, x2)
                if t_near <= t_far and t_near > 0 and t_near < best:
                    best = t_near
                    code = j
                    # The entry face is on the axis whose slab was entered last.
                    if e1 >= e0 and e1 >= e2:
                        best_face = 2 + (1 if d1 < 0 else 0)
                    elif e2 >= e0 and e2 > e1:
                        best_face = 4 + (1 if d2 < 0 else 0)
                    else:
                        best_face = 0 + (1 if d0 < 0 else 0)
            hit[k] = code
            face[k] = best_face if code >= 0 else 6
            t_hit[k] = best
            if code >= 0:
                tag_counts[ti, box_tag[code]] += 1
        _shade_tile(
            ti, hit, face, t_hit, dirs, log2_spacing, start, lo, hi, face_tex, emissive,
            planes, sky_tex, atlas, aw, ah, light_table, fog_m, fog_rgb, origin, s2, per_tile,
            log2_s, tile, tiles_x, width, height, image,
        )  # fmt: skip


@njit(cache=True, inline="always")
def _sample_texcoord(k, hit, face, t_hit, dirs, log2_spacing, start, lo, hi, face_tex, planes,
                     sky_tex, aw, ah, origin, out):  # fmt: skip
    """Texture coordinates of sample ``k`` into ``out`` (6,).

    ``out`` holds the texture index, (tu, tv) level-0 texels, the log2 part of the
    level of detail, the light class and the :func:`_footprint` product: the level
    of detail is ``out[3] + 0.5 * log2(out[5])``.
    """
    code = hit[k]
    t = t_hit[k]
    spacing = log2_spacing[start + k]
    if code == SKY:  # equirectangular upper hemisphere: columns azimuth, rows elevation down
        w, h = aw[sky_tex], ah[sky_tex]
        elevation = math.asin(min(max(dirs[k, 2], 0.0), 1.0))
        out[0] = sky_tex
        out[1] = (math.atan2(dirs[k, 1], dirs[k, 0]) / (2 * math.pi) + 0.5) * w
        out[2] = (1.0 - elevation * (2 / math.pi)) * h
        out[3] = spacing + math.log2(w / (2 * math.pi))
        out[4] = 8
        out[5] = 1.0
    elif code < 0:  # ground or ceiling
        q = 0 if code == GROUND else 1
        tex = int(planes[q, 2])
        ppm_u = aw[tex] / planes[q, 5]
        ppm_v = ah[tex] / planes[q, 6]
        out[0] = tex
        out[1] = (origin[0] + t * dirs[k, 0] - planes[q, 3]) * ppm_u
        out[2] = (origin[1] + t * dirs[k, 1] - planes[q, 4]) * ppm_v
        out[3] = spacing
        out[4] = 6 + q
        out[5] = _footprint(t, ppm_u * ppm_v, dirs[k, 2])
    else:
        f = face[k]
        axis = f // 2
        ua, va = U_AXIS[axis], V_AXIS[axis]
        pu = origin[ua] + t * dirs[k, ua]
        pv = origin[va] + t * dirs[k, va]
        u = (hi[code, ua] - pu) if FLIP_U[f] else (pu - lo[code, ua])
        v = (hi[code, va] - pv) if axis < 2 else (pv - lo[code, va])
        tex = face_tex[code, f]
        ppm_u = aw[tex] / max(hi[code, ua] - lo[code, ua], 1e-6)
        ppm_v = ah[tex] / max(hi[code, va] - lo[code, va], 1e-6)
        out[0] = tex
        out[1] = u * ppm_u
        out[2] = v * ppm_v
        out[3] = spacing
        out[4] = f
        out[5] = _footprint(t, ppm_u * ppm_v, dirs[k, axis])


@njit(cache=True, inline="always")
def _shade_tile(ti, hit, face, t_hit, dirs, log2_spacing, start, lo, hi, face_tex, emissive,
                planes, sky_tex, atlas, aw, ah, light_table, fog_m, fog_rgb, origin, s2,
                per_tile, log2_s, tile, tiles_x, width, height, image):  # fmt: skip
    """Texture, light and resolve the pixels of tile ``ti``.

    Geometry is resolved per sample, texture per pixel where it can be (as
    multisample anti-aliasing does): a pixel whose samples all hit the same face
    is textured once, at the mean of its samples' texture coordinates (the pixel
    centre, the mapping being affine to well below a texel across a pixel) with
    the footprint of the whole pixel. Other pixels (edges, the image-circle
    border) average their samples' own colours; invalid samples add black.
    """
    row0 = (ti // tiles_x) * tile
    col0 = (ti % tiles_x) * tile
    coords = np.empty((s2, 6))
    rgb = np.empty(3)
    acc = np.empty(3)
    for p in range(per_tile):
        row, col = row0 + p // tile, col0 + p % tile
        if row >= height or col >= width:
            continue
        uniform = True
        first = p
        h0, f0 = hit[first], face[first]
        for s in range(s2):
            k = s * per_tile + p
            if face[k] < 0 or hit[k] != h0 or face[k] != f0:
                uniform = False
                break
            if h0 >= 0 and not math.isnan(emissive[h0, 0]):
                uniform = False
                break
        if uniform:
            u_min = v_min = math.inf
            u_max = v_max = -math.inf
            for s in range(s2):
                k = s * per_tile + p
                _sample_texcoord(k, hit, face, t_hit, dirs, log2_spacing, start, lo, hi,
                                 face_tex, planes, sky_tex, aw, ah, origin, coords[s])  # fmt: skip
                u_min, u_max = min(u_min, coords[s, 1]), max(u_max, coords[s, 1])
                v_min, v_max = min(v_min, coords[s, 2]), max(v_max, coords[s, 2])
            uniform = u_max - u_min < UNIFORM_SPAN and v_max - v_min < UNIFORM_SPAN
        acc[0] = acc[1] = acc[2] = 0.0
        if uniform:
            # The mean of the samples' levels of detail, one log2 for the pixel.
            tu = tv = lod = dist = log_area = 0.0
            area = 1.0
            for s in range(s2):
                tu += coords[s, 1]
                tv += coords[s, 2]
                lod += coords[s, 3]
                dist += min(t_hit[s * per_tile + p], 1e6)
                area *= coords[s, 5]
                if area > 1e150:  # many samples: keep the product finite
                    log_area += math.log2(area)
                    area = 1.0
            lod += 0.5 * (log_area + math.log2(area))
            _fetch(atlas, int(coords[0, 0]), tu / s2, tv / s2, lod / s2 + log2_s, rgb)
            _light(rgb, int(coords[0, 4]), dist / s2, light_table, fog_m, fog_rgb, acc, 1.0)
        else:
            for s in range(s2):
                k = s * per_tile + p
                code = hit[k]
                if face[k] < 0:
                    continue
                if code >= 0 and not math.isnan(emissive[code, 0]):
                    for c in range(3):
                        acc[c] += emissive[code, c] / s2
                    continue
                _sample_texcoord(k, hit, face, t_hit, dirs, log2_spacing, start, lo, hi,
                                 face_tex, planes, sky_tex, aw, ah, origin, coords[0])  # fmt: skip
                lod = coords[0, 3] + 0.5 * math.log2(coords[0, 5])
                _fetch(atlas, int(coords[0, 0]), coords[0, 1], coords[0, 2], lod, rgb)
                _light(rgb, int(coords[0, 4]), min(t_hit[k], 1e6), light_table, fog_m,
                       fog_rgb, acc, 1.0 / s2)  # fmt: skip
        for c in range(3):
            image[row, col, c] = min(max(acc[c], 0.0), 255.0)


@njit(cache=True, inline="always")
def _light(albedo, light_class, dist, light_table, fog_m, fog_rgb, acc, weight):
    """Add ``weight`` times the lit (and hazed) colour of ``albedo`` into ``acc``."""
    keep = math.exp(-dist / fog_m) if fog_m > 0 else 1.0
    for c in range(3):
        shaded = albedo[c] * light_table[light_class, c]
        if fog_m > 0:
            shaded = fog_rgb[c] + keep * (shaded - fog_rgb[c])
        acc[c] += weight * shaded
