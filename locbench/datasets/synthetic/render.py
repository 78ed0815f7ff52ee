"""A vectorized ray caster for worlds of axis-aligned boxes, planes and a sky.

Every pixel is sampled ``s x s`` times (supersampled anti-aliasing); every
sample is one ray through the camera model (:meth:`Camera.unproject`, pixel
centres at +0.5 as COLMAP has them), so the geometry is exact for any lens,
including a 180° equidistant fisheye. Hits are found analytically (slab test
for boxes, plane equations for the ground and ceiling); colour comes from a
mip-mapped texture atlas fetched trilinearly, lit by an ambient term and a
directional light.

Speed without per-pixel Python loops: samples are stored tile by tile (16 x 16
pixels); four planes through the camera centre bound each tile's rays, and a
box is slab-tested only against the rays of the tiles whose planes it is not
entirely outside of. Boxes are visited front to back, and a tile whose rays all
hit something nearer than a box skips that box. Arrays are one per component
(x, y, z) in float32 and int32, because numpy is several times faster on
contiguous 1-D arrays than on strided columns or int64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from locbench.cameras import Camera, EquidistantFisheyeCamera
from locbench.geometry import Pose

TILE = 16  # pixels per tile side
SKY, GROUND, CEILING = -1, -2, -3  # hit codes below zero; >= 0 is a box index
F32 = np.float32


# --------------------------------------------------------------------------- textures


@dataclass(frozen=True, eq=False)
class Atlas:
    """All textures of a world packed into one mip-mapped atlas.

    Attributes:
        data: every level's texels, RGB packed as ``r | g << 8 | b << 16`` (uint32, flat).
        level_base: (L,) int64 offset of each level in ``data``.
        level_width: (L,) int64 row length of each level, texels.
        x0, y0, width, height: (K,) int32 level-0 rectangle of each texture, texels;
            ``x0, y0`` are multiples of ``2 ** (L - 1)``, so every level stays aligned.
    """

    data: np.ndarray
    level_base: np.ndarray
    level_width: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    width: np.ndarray
    height: np.ndarray

    @property
    def levels(self) -> int:
        return len(self.level_base)

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)

    @classmethod
    def pack(cls, textures: list[np.ndarray], levels: int = 5, pad: int = 4) -> Atlas:
        """Pack RGB uint8 textures (h, w, 3) with ``pad`` edge-replicated texels, then mip-map.

        The coarsest levels blend a texture's edge with its neighbour's border by
        less than a texel; samples that coarse cover many texels anyway.
        """
        import cv2

        align = 2 ** (levels - 1)
        sizes = [(t.shape[1] + 2 * pad, t.shape[0] + 2 * pad) for t in textures]
        sizes = [(-(-w // align) * align, -(-h // align) * align) for w, h in sizes]
        total_area = sum(w * h for w, h in sizes)
        width = max(max(w for w, _ in sizes), int(math.sqrt(total_area)) // align * align, align)
        order = sorted(range(len(textures)), key=lambda i: (-sizes[i][1], i))
        positions: dict[int, tuple[int, int]] = {}
        x = y = shelf = 0
        for i in order:  # shelf packing, tallest first
            w, h = sizes[i]
            if x + w > width:
                x, y, shelf = 0, y + shelf, 0
            positions[i] = (x, y)
            x, shelf = x + w, max(shelf, h)
        height = y + shelf
        image = np.zeros((height, width, 3), np.uint8)
        rect = np.zeros((len(textures), 4), np.int32)
        for i, texture in enumerate(textures):
            px, py = positions[i]
            h, w = texture.shape[:2]
            padded = cv2.copyMakeBorder(texture, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
            image[py : py + h + 2 * pad, px : px + w + 2 * pad] = padded
            rect[i] = (px + pad, py + pad, w, h)
        chunks, bases, widths, offset = [], [], [], 0
        level_image = image
        for level in range(levels):
            if level:
                size = (width >> level, height >> level)
                level_image = cv2.resize(level_image, size, interpolation=cv2.INTER_AREA)
            packed = level_image.astype(np.uint32)
            flat = (packed[..., 0] | (packed[..., 1] << 8) | (packed[..., 2] << 16)).ravel()
            chunks.append(flat)
            bases.append(offset)
            widths.append(level_image.shape[1])
            offset += flat.size
        return cls(
            np.concatenate(chunks),
            np.array(bases, np.int64),
            np.array(widths, np.int64),
            *(np.ascontiguousarray(rect[:, k]) for k in range(4)),
        )

    def fetch(
        self, tex: np.ndarray, tu: np.ndarray, tv: np.ndarray, lod: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trilinear texture lookup.

        Args:
            tex: (N,) int32 texture index.
            tu, tv: (N,) float32 level-0 texel coordinates (column, row; texel
                centres at +0.5).
            lod: (N,) float32 level of detail: log2 of the footprint in level-0 texels.
        Returns:
            r, g, b: (N,) float32 in [0, 255].
        """
        lod = np.minimum(np.maximum(lod, F32(0.0)), F32(self.levels - 1.001))
        level = lod.astype(np.int32)
        frac = lod - level
        x0 = np.take(self.x0, tex)
        y0 = np.take(self.y0, tex)
        w = np.take(self.width, tex)
        h = np.take(self.height, tex)
        near = self._bilinear(x0, y0, w, h, tu, tv, level)
        far = self._bilinear(x0, y0, w, h, tu, tv, level + 1)
        return tuple(a + frac * (b - a) for a, b in zip(near, far, strict=True))

    def _bilinear(self, x0, y0, w, h, tu, tv, level):
        scale = np.ldexp(F32(1.0), -level)
        x0, y0 = x0 >> level, y0 >> level
        w_max = np.maximum(w >> level, 1) - 1
        h_max = np.maximum(h >> level, 1) - 1
        fu = tu * scale - F32(0.5)
        fv = tv * scale - F32(0.5)
        iu, iv = np.floor(fu), np.floor(fv)
        au, av = fu - iu, fv - iv
        iu, iv = iu.astype(np.int32), iv.astype(np.int32)
        # Clamp inside the texture; its border in the atlas replicates the edge as well.
        u0 = np.minimum(np.maximum(iu, 0), w_max) + x0
        u1 = np.minimum(np.maximum(iu + 1, 0), w_max) + x0
        base = np.take(self.level_base, level)
        stride = np.take(self.level_width, level)
        row0 = (np.minimum(np.maximum(iv, 0), h_max) + y0) * stride + base
        row1 = (np.minimum(np.maximum(iv + 1, 0), h_max) + y0) * stride + base
        corners = [
            np.take(self.data, row0 + u0),
            np.take(self.data, row0 + u1),
            np.take(self.data, row1 + u0),
            np.take(self.data, row1 + u1),
        ]
        out = []
        for shift in (0, 8, 16):
            c00, c01, c10, c11 = (((c >> shift) & 255).astype(F32) for c in corners)
            top = c00 + au * (c01 - c00)
            bottom = c10 + au * (c11 - c10)
            out.append(top + av * (bottom - top))
        return out


# --------------------------------------------------------------------------- scene content


@dataclass(frozen=True)
class Lighting:
    """Illumination of one walk.

    Attributes:
        sun_dir: (3,) unit vector towards the light, world frame.
        sun_rgb: (3,) light colour times intensity (multiplies albedo).
        ambient_rgb: (3,) ambient colour times intensity.
        sky_rgb: (3,) multiplier of the sky texture.
        fog_m: distance at which haze reaches 63 % (0 = no haze).
        fog_rgb: (3,) haze colour, 0-255.
    """

    sun_dir: tuple[float, float, float]
    sun_rgb: tuple[float, float, float]
    ambient_rgb: tuple[float, float, float]
    sky_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    fog_m: float = 0.0
    fog_rgb: tuple[float, float, float] = (200.0, 205.0, 210.0)


@dataclass(frozen=True)
class Box:
    """One axis-aligned box.

    Attributes:
        lo, hi: corners (3,), metres, world frame.
        face_tex: texture index per face, faces ordered -x, +x, -y, +y, -z, +z. On a
            vertical face texture rows run down and columns run left to right as seen
            from outside; on a horizontal face columns follow +x and rows +y.
        emissive: an unlit flat colour (0-255) instead of the textures (markers).
        tag: a user tag, e.g. 1 for the dynamic occluder (0: static world).
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    face_tex: tuple[int, int, int, int, int, int] = (0, 0, 0, 0, 0, 0)
    emissive: tuple[float, float, float] | None = None
    tag: int = 0


@dataclass(frozen=True, eq=False)
class Boxes:
    """Many :class:`Box` as arrays: ``lo, hi`` (B, 3), ``face_tex`` (B, 6), ``emissive``
    (B, 3) with NaN rows for textured boxes, ``tag`` (B,)."""

    lo: np.ndarray
    hi: np.ndarray
    face_tex: np.ndarray
    emissive: np.ndarray
    tag: np.ndarray

    def __len__(self) -> int:
        return len(self.lo)

    @classmethod
    def build(cls, items: list[Box]) -> Boxes:
        lo = np.array([b.lo for b in items], np.float64).reshape(-1, 3)
        hi = np.array([b.hi for b in items], np.float64).reshape(-1, 3)
        if np.any(hi <= lo):
            raise ValueError("a box has a non-positive extent")
        tex = np.array([b.face_tex for b in items], np.int32).reshape(-1, 6)
        emissive = np.array(
            [b.emissive if b.emissive is not None else (np.nan,) * 3 for b in items], np.float32
        ).reshape(-1, 3)
        tag = np.array([b.tag for b in items], np.int32)
        return cls(lo, hi, tex, emissive, tag)

    @staticmethod
    def concat(a: Boxes, b: Boxes) -> Boxes:
        return Boxes(*(np.concatenate([getattr(a, k), getattr(b, k)]) for k in _BOX_FIELDS))


_BOX_FIELDS = ("lo", "hi", "face_tex", "emissive", "tag")


@dataclass(frozen=True)
class PlaneTexture:
    """A horizontal plane ``z = height`` whose texture covers ``origin + [0, size]`` (m).

    Texture columns follow +x and rows +y; outside the rectangle the edge texels repeat.
    """

    height: float
    tex: int
    origin: tuple[float, float]
    size: tuple[float, float]


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """Everything the renderer needs of a world: boxes, planes, sky and textures.

    The ground faces up (seen from above), the optional ceiling faces down.
    """

    boxes: Boxes
    atlas: Atlas
    ground: PlaneTexture
    ceiling: PlaneTexture | None
    sky_tex: int


# --------------------------------------------------------------------------- rays per camera


class RayLayout:
    """The sample rays of one camera, tile by tile.

    Sample ``k`` of tile ``i`` is ray ``i * tile_samples + k``; inside a tile the
    sub-sample index is outermost, then pixel row, then pixel column, so that
    averaging the sub-samples adds contiguous blocks.

    Attributes:
        rays: camera-frame unit rays, three (M,) float32 arrays (x right, y down, z forward).
        log2_spacing: (M,) float32 log2 of the angle to the neighbouring sample (rad).
        valid: (M,) bool: inside the image and inside the image circle.
        tile_axis_cam: (T, 3) unit axis of each tile's ray cone; ``tile_half_angle`` (T,) rad.
        coverage: (H, W) float32 fraction of each pixel's samples that are valid.
    """

    def __init__(self, camera: Camera, supersample: int, circle_deg: float | None = None):
        if supersample < 1:
            raise ValueError("supersample must be >= 1")
        self.camera = camera
        self.supersample = s = int(supersample)
        width, height = camera.width, camera.height
        self.tiles_x, self.tiles_y = -(-width // TILE), -(-height // TILE)
        self.tile_samples = TILE * TILE * s * s
        ty, tx, sy, sx, py, px = np.meshgrid(
            np.arange(self.tiles_y),
            np.arange(self.tiles_x),
            np.arange(s),
            np.arange(s),
            np.arange(TILE),
            np.arange(TILE),
            indexing="ij",
        )
        col = (tx * TILE + px).ravel()
        row = (ty * TILE + py).ravel()
        uv = np.stack([col + (sx.ravel() + 0.5) / s, row + (sy.ravel() + 0.5) / s], axis=1)
        rays = camera.unproject(uv)
        valid = (col < width) & (row < height)
        if circle_deg is not None:
            valid &= rays[:, 2] >= math.cos(math.radians(circle_deg)) - 1e-12
        # Angular spacing of neighbouring samples sets the texture level of detail.
        spacing = np.sqrt(
            _angle(rays, camera.unproject(uv + [1.0 / s, 0.0]))
            * _angle(rays, camera.unproject(uv + [0.0, 1.0 / s]))
        )
        self.rays = tuple(np.ascontiguousarray(rays[:, k], dtype=F32) for k in range(3))
        self.log2_spacing = np.log2(np.maximum(spacing, 1e-9)).astype(F32)
        self.valid = valid
        n_tiles = self.tiles_x * self.tiles_y
        tile_rays = rays.reshape(n_tiles, self.tile_samples, 3)
        tile_valid = valid.reshape(n_tiles, self.tile_samples)
        self.tile_active = tile_valid.any(axis=1)
        axis = (tile_rays * tile_valid[..., None]).sum(axis=1)
        norm = np.linalg.norm(axis, axis=1, keepdims=True)
        axis = np.where(norm > 1e-9, axis / np.maximum(norm, 1e-12), [0.0, 0.0, 1.0])
        cos = np.where(tile_valid, np.einsum("tkc,tc->tk", tile_rays, axis), 1.0)
        self.tile_axis_cam = axis
        # The margin covers float32 rounding of the rays.
        self.tile_half_angle = np.arccos(np.clip(cos.min(axis=1), -1.0, 1.0)) + 1e-4
        self.tile_planes_cam, self.tile_plane_slack = self._tile_planes(tile_rays, tile_valid)
        self.active = np.repeat(self.tile_active, self.tile_samples) & valid
        self.coverage = self.resolve(valid.astype(F32))

    def _tile_planes(self, tile_rays, tile_valid):
        """Four planes through the camera centre bounding each tile's rays.

        A plane's normal ``n`` (camera frame) and slack ``e`` satisfy
        ``n . r + e >= 0`` for every valid ray ``r`` of the tile. The planes pass
        through the rays of the tile's pixel corners; the slack absorbs the bulge of
        a fisheye's curved tile edges (and float32 rounding).
        """
        cam = self.camera
        x0 = np.arange(self.tiles_x) * TILE
        y0 = np.arange(self.tiles_y) * TILE
        gx, gy = np.meshgrid(x0, y0)
        gx, gy = gx.ravel().astype(float), gy.ravel().astype(float)
        x1 = np.minimum(gx + TILE, cam.width)
        y1 = np.minimum(gy + TILE, cam.height)
        corners = [(gx, gy), (x1, gy), (x1, y1), (gx, y1)]
        rays = [cam.unproject(np.stack(c, axis=1)) for c in corners]
        centre = cam.unproject(np.stack([(gx + x1) / 2, (gy + y1) / 2], axis=1))
        normals = []
        for k in range(4):
            n = np.cross(rays[k], rays[(k + 1) % 4])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            n *= np.where(np.einsum("ij,ij->i", n, centre) < 0, -1.0, 1.0)[:, None]
            normals.append(n)
        planes = np.stack(normals, axis=1)  # (T, 4, 3)
        dots = np.einsum("tkc,tpc->tpk", tile_rays, planes)  # (T, 4, samples)
        dots = np.where(tile_valid[:, None, :], dots, np.inf)
        slack = np.maximum(-dots.min(axis=2), 0.0) + 1e-4
        slack[~self.tile_active] = 0.0
        return planes, slack

    def resolve_pixels(self, values: np.ndarray) -> np.ndarray:
        """Arrange per-pixel values in tile order (T * 256,) into an (H, W) image."""
        image = values.reshape(self.tiles_y, self.tiles_x, TILE, TILE).transpose(0, 2, 1, 3)
        image = image.reshape(self.tiles_y * TILE, self.tiles_x * TILE)
        return np.ascontiguousarray(image[: self.camera.height, : self.camera.width])

    def resolve(self, values: np.ndarray) -> np.ndarray:
        """Average per-sample values (M,) into an (H, W) image."""
        s2 = self.supersample**2
        blocks = values.reshape(self.tiles_y * self.tiles_x, s2, TILE * TILE)
        total = blocks[:, 0].copy()
        for k in range(1, s2):
            total += blocks[:, k]
        total *= F32(1.0 / s2)
        image = total.reshape(self.tiles_y, self.tiles_x, TILE, TILE).transpose(0, 2, 1, 3)
        image = image.reshape(self.tiles_y * TILE, self.tiles_x * TILE)
        return np.ascontiguousarray(image[: self.camera.height, : self.camera.width])


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    return np.arctan2(cross, np.einsum("ij,ij->i", a, b))


def image_circle_deg(camera: Camera) -> float | None:
    """Half-angle of a fisheye's image circle (half its horizontal field of view), or None."""
    if isinstance(camera, EquidistantFisheyeCamera):
        return camera.horizontal_fov_deg / 2
    return None


# --------------------------------------------------------------------------- renderer


@dataclass
class RenderResult:
    """One rendered frame.

    Attributes:
        image: (H, W, 3) float32 in [0, 255]: the valid samples' colours averaged over
            all of a pixel's samples (so pixels outside the image circle are black).
        coverage: (H, W) fraction of each pixel's samples inside the image circle.
        tag_fraction: ``{tag: fraction of valid samples that hit a box with that tag}``
            for non-zero tags (e.g. how much of the frame the occluder covers).
    """

    image: np.ndarray
    coverage: np.ndarray
    tag_fraction: dict[int, float]

    def finish(self, fill_rgb) -> np.ndarray:
        """uint8 (H, W, 3) image, the part outside the image circle filled with ``fill_rgb``."""
        fill = np.asarray(fill_rgb, F32)
        out = self.image + (F32(1.0) - self.coverage)[..., None] * fill
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)


class Renderer:
    """Renders a :class:`SceneGeometry` through one camera.

    Args:
        geometry: the static world.
        camera: the lens (any :class:`Camera` with ``unproject``).
        supersample: samples per pixel along each axis (1 = no anti-aliasing).
        circle_deg: for a fisheye, the image circle's half-angle; samples beyond it
            are not rendered (:meth:`RenderResult.finish` fills their pixels).
    """

    def __init__(
        self,
        geometry: SceneGeometry,
        camera: Camera,
        supersample: int = 2,
        circle_deg: float | None = None,
    ):
        self.geometry = geometry
        self.camera = camera
        self.layout = RayLayout(camera, supersample, circle_deg)
        self.tested = 0  # box-ray slab tests so far (a work counter for benchmarks)
        self._tex_w = geometry.atlas.width.astype(F32)
        self._tex_h = geometry.atlas.height.astype(F32)

    def render(
        self, cam_from_world: Pose, lighting: Lighting, extra: Boxes | None = None
    ) -> RenderResult:
        """Render one frame; ``extra`` boxes (dynamic objects, markers) join the world."""
        geometry, layout = self.geometry, self.layout
        boxes = geometry.boxes
        if extra is not None and len(extra):
            boxes = Boxes.concat(boxes, extra)
        rotation = np.asarray(cam_from_world.R, np.float64)
        origin = cam_from_world.centre
        rx, ry, rz = layout.rays
        # World ray d = R^T d_cam, one component at a time.
        r32 = rotation.astype(F32)
        dirs = tuple(r32[0, k] * rx + r32[1, k] * ry + r32[2, k] * rz for k in range(3))
        n = len(rx)
        t_best = np.full(n, np.inf, F32)
        hit = np.full(n, SKY, np.int32)
        face = np.zeros(n, np.int8)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = tuple(F32(1.0) / d for d in dirs)
            for code, plane in ((GROUND, geometry.ground), (CEILING, geometry.ceiling)):
                if plane is None:
                    continue
                t_plane = F32(plane.height - origin[2]) * inv[2]
                sel = np.flatnonzero(t_plane > 0)
                t_best[sel] = t_plane[sel]
                hit[sel] = code
            # Samples outside the image circle: t = 0, so no box test accepts them.
            t_best[~layout.valid] = 0.0
            self._intersect(boxes, origin, rotation, dirs, inv, t_best, hit, face)
        channels = self._shade(boxes, origin, dirs, t_best, hit, face, lighting)
        image = np.stack(channels, axis=-1)
        np.clip(image, 0.0, 255.0, out=image)
        return RenderResult(image, layout.coverage, self._tag_fractions(boxes, hit))

    def _intersect(self, boxes, origin, rotation, dirs, inv, t_best, hit, face):
        layout = self.layout
        if not len(boxes):
            return
        ts = layout.tile_samples
        # A box is culled for a tile when all its corners lie outside one of the tile's
        # planes (outside = n . v + e |v| < 0, a convex set, so the box is outside too).
        box_ids = np.arange(len(boxes))
        n_boxes = len(boxes)
        corners = (
            np.concatenate(
                [
                    np.where(np.array(bits)[None, :] == 1, boxes.hi, boxes.lo)
                    for bits in _CORNER_BITS
                ]
            )
            - origin
        )  # (8 * B, 3), corner-major
        lengths = np.linalg.norm(corners, axis=1).astype(F32)
        planes = (layout.tile_planes_cam.reshape(-1, 3) @ rotation).astype(F32)  # R^T n
        f = planes @ corners.astype(F32).T  # (4T, 8B)
        f += layout.tile_plane_slack.reshape(-1, 1).astype(F32) * lengths[None, :]
        f = f.reshape(len(planes), 8, n_boxes)
        nearest_corner = f[:, 0].copy()
        for k in range(1, 8):
            np.maximum(nearest_corner, f[:, k], out=nearest_corner)
        outside = nearest_corner.reshape(-1, 4, n_boxes) < 0  # (T, 4, B)
        candidate = ~(outside[:, 0] | outside[:, 1] | outside[:, 2] | outside[:, 3])
        candidate &= layout.tile_active[:, None]  # (T, B)
        candidate = np.ascontiguousarray(candidate.T)
        lo, hi = boxes.lo[box_ids], boxes.hi[box_ids]
        nearest = np.linalg.norm(np.maximum(np.maximum(lo - origin, origin - hi), 0.0), axis=1)
        tile_far = t_best.reshape(-1, ts).max(axis=1)
        tile_far[~layout.tile_active] = -np.inf
        local = np.arange(ts)
        o32 = origin.astype(F32)
        neg_bits = (dirs[0] < 0).astype(np.int8)
        neg_bits |= (dirs[1] < 0).astype(np.int8) << 1
        neg_bits |= (dirs[2] < 0).astype(np.int8) << 2
        for j in np.argsort(nearest, kind="stable"):
            tiles = np.flatnonzero(candidate[j] & (tile_far > nearest[j]))
            if not len(tiles):
                continue
            b = int(box_ids[j])
            idx = (tiles[:, None] * ts + local).ravel()
            self.tested += len(idx)
            near_axes = []
            t_near = t_far = None
            for k in range(3):
                inv_k = np.take(inv[k], idx)
                t1 = F32(lo[j, k] - o32[k]) * inv_k
                t2 = F32(hi[j, k] - o32[k]) * inv_k
                entry, leave = np.minimum(t1, t2), np.maximum(t1, t2)
                near_axes.append(entry)
                t_near = entry if t_near is None else np.maximum(t_near, entry)
                t_far = leave if t_far is None else np.minimum(t_far, leave)
            current = np.take(t_best, idx)
            ok = np.flatnonzero((t_near <= t_far) & (t_near > 0) & (t_near < current))
            if not len(ok):
                continue
            target = idx[ok]
            t_hit = t_near[ok]
            t_best[target] = t_hit
            hit[target] = b
            # The entry face is on the axis whose slab was entered last.
            ex, ey, ez = (a[ok] for a in near_axes)
            axis = np.where((ey >= ex) & (ey >= ez), 1, np.where((ez >= ex) & (ez > ey), 2, 0))
            negative = (np.take(neg_bits, target) >> axis) & 1
            face[target] = axis * 2 + negative  # a ray going -axis enters the + face
            current[ok] = t_hit
            tile_far[tiles] = current.reshape(-1, ts).max(axis=1)

    def _shade(self, boxes, origin, dirs, t_best, hit, face, lighting: Lighting):
        geometry, layout, atlas = self.geometry, self.layout, self.geometry.atlas
        n = len(t_best)
        active = layout.active
        sun = np.asarray(lighting.sun_dir, np.float64)
        sun_rgb = np.asarray(lighting.sun_rgb, np.float64)
        ambient = np.asarray(lighting.ambient_rgb, np.float64)
        # Light per surface class: six box faces, ground, ceiling, sky.
        normals = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1],
                            [0, 0, 1], [0, 0, -1]], np.float64)  # fmt: skip
        light_table = ambient + np.maximum(normals @ sun, 0.0)[:, None] * sun_rgb
        light_table = np.vstack([light_table, lighting.sky_rgb]).astype(F32)  # (9, 3)
        light_class = np.full(n, 8, np.int32)
        tex = np.zeros(n, np.int32)
        tu = np.zeros(n, F32)
        tv = np.zeros(n, F32)
        lod = np.zeros(n, F32)
        o32 = origin.astype(F32)
        log2_spacing = layout.log2_spacing

        sky = np.flatnonzero(active & (hit == SKY))
        if len(sky):  # equirectangular upper hemisphere: columns azimuth, rows elevation down
            k = geometry.sky_tex
            w, h = int(atlas.width[k]), int(atlas.height[k])
            dx, dy, dz = (np.take(d, sky) for d in dirs)
            tex[sky] = k
            tu[sky] = (np.arctan2(dy, dx) * F32(1 / (2 * np.pi)) + F32(0.5)) * F32(w)
            elevation = np.arcsin(np.minimum(np.maximum(dz, F32(0.0)), F32(1.0)))
            tv[sky] = (F32(1.0) - elevation * F32(2 / np.pi)) * F32(h)
            lod[sky] = np.take(log2_spacing, sky) + F32(np.log2(w / (2 * np.pi)))

        for code, plane, cls in ((GROUND, geometry.ground, 6), (CEILING, geometry.ceiling, 7)):
            if plane is None:
                continue
            sel = np.flatnonzero(active & (hit == code))
            if not len(sel):
                continue
            t = np.take(t_best, sel)
            dz = np.take(dirs[2], sel)
            px = o32[0] + t * np.take(dirs[0], sel)
            py = o32[1] + t * np.take(dirs[1], sel)
            ppm_u = atlas.width[plane.tex] / plane.size[0]
            ppm_v = atlas.height[plane.tex] / plane.size[1]
            tex[sel] = plane.tex
            tu[sel] = (px - F32(plane.origin[0])) * F32(ppm_u)
            tv[sel] = (py - F32(plane.origin[1])) * F32(ppm_v)
            lod[sel] = _lod(t, np.take(log2_spacing, sel), F32(math.sqrt(ppm_u * ppm_v)), dz)
            light_class[sel] = cls

        on_box = active & (hit >= 0)
        flat_mask = np.zeros(n, bool)
        if on_box.any():
            lo32, hi32 = boxes.lo.astype(F32), boxes.hi.astype(F32)
            for f in range(6):
                sel = np.flatnonzero(on_box & (face == f))
                if not len(sel):
                    continue
                axis = f // 2
                u_axis, v_axis = _U_AXIS[axis], _V_AXIS[axis]
                b = np.take(hit, sel)
                t = np.take(t_best, sel)
                pu = o32[u_axis] + t * np.take(dirs[u_axis], sel)
                pv = o32[v_axis] + t * np.take(dirs[v_axis], sel)
                u_lo, u_hi = np.take(lo32[:, u_axis], b), np.take(hi32[:, u_axis], b)
                v_lo, v_hi = np.take(lo32[:, v_axis], b), np.take(hi32[:, v_axis], b)
                u = (u_hi - pu) if _FLIP_U[f] else (pu - u_lo)
                v = (v_hi - pv) if axis < 2 else (pv - v_lo)
                k = np.take(boxes.face_tex[:, f], b)
                ppm_u = np.take(self._tex_w, k) / np.maximum(u_hi - u_lo, F32(1e-6))
                ppm_v = np.take(self._tex_h, k) / np.maximum(v_hi - v_lo, F32(1e-6))
                tex[sel] = k
                tu[sel] = u * ppm_u
                tv[sel] = v * ppm_v
                cos = np.take(dirs[axis], sel)
                lod[sel] = _lod(t, np.take(log2_spacing, sel), np.sqrt(ppm_u * ppm_v), cos)
                light_class[sel] = f
            flat_mask[on_box] = np.isfinite(boxes.emissive[hit[on_box], 0])

        return self._fetch_and_light(tex, tu, tv, lod, light_class, flat_mask, hit, face,
                                     t_best, boxes, light_table, lighting)  # fmt: skip

    def _fetch_and_light(self, tex, tu, tv, lod, light_class, flat_mask, hit, face, t_best,
                         boxes, light_table, lighting):  # fmt: skip
        """Texture and light the samples; returns the (H, W) r, g, b pixel images.

        Geometry is resolved per sample, texture per pixel where it can be (as
        multisample anti-aliasing does): a pixel whose samples all hit the same
        face is textured once, at the mean of its samples' texture coordinates
        (the pixel centre, the mapping being affine to well below a texel across
        a pixel) with the footprint of the whole pixel. Other pixels (edges, the
        image-circle border) average their samples' own colours.
        """
        layout = self.layout
        s2 = layout.supersample**2
        n_tiles = layout.tiles_x * layout.tiles_y
        per_tile = TILE * TILE
        active = layout.active

        def blocks(a):
            return a.reshape(n_tiles, s2, per_tile)

        uniform = blocks(active)[:, 0] & ~blocks(flat_mask)[:, 0]
        h0, f0 = blocks(hit)[:, 0], blocks(face)[:, 0]
        u_min = u_max = blocks(tu)[:, 0]
        v_min = v_max = blocks(tv)[:, 0]
        for k in range(1, s2):
            uniform &= blocks(active)[:, k] & (blocks(hit)[:, k] == h0)
            uniform &= blocks(face)[:, k] == f0
            u_min, u_max = np.minimum(u_min, blocks(tu)[:, k]), np.maximum(u_max, blocks(tu)[:, k])
            v_min, v_max = np.minimum(v_min, blocks(tv)[:, k]), np.maximum(v_max, blocks(tv)[:, k])
        # A pixel spanning many texels (the sky's azimuth seam) is not uniform.
        uniform &= (u_max - u_min < 64) & (v_max - v_min < 64)
        uniform_pix = np.flatnonzero(uniform.ravel())  # index into (n_tiles * per_tile)
        # Samples of the other pixels, textured one by one.
        sample_mask = active & ~flat_mask & ~np.tile(uniform[:, None, :], (1, s2, 1)).ravel()
        samples = np.flatnonzero(sample_mask)
        tile_of, pix_of = np.divmod(uniform_pix, per_tile)
        first = tile_of * (s2 * per_tile) + pix_of  # sample 0 of each uniform pixel

        def mean_over_pixel(a):
            total = np.take(a, first).astype(F32)
            for k in range(1, s2):
                total += np.take(a, first + k * per_tile)
            return total * F32(1.0 / s2)

        lod_pix = mean_over_pixel(lod) + F32(math.log2(layout.supersample))
        q_tex = np.concatenate([np.take(tex, first), np.take(tex, samples)])
        q_tu = np.concatenate([mean_over_pixel(tu), np.take(tu, samples)])
        q_tv = np.concatenate([mean_over_pixel(tv), np.take(tv, samples)])
        q_lod = np.concatenate([lod_pix, np.take(lod, samples)])
        q_cls = np.concatenate([np.take(light_class, first), np.take(light_class, samples)])
        albedo = self.geometry.atlas.fetch(q_tex, q_tu, q_tv, q_lod)
        fog_keep = None
        if lighting.fog_m > 0:
            t_min = F32(1e6)
            q_t = np.concatenate([mean_over_pixel(np.minimum(t_best, t_min)),
                                  np.minimum(np.take(t_best, samples), t_min)])  # fmt: skip
            fog_keep = np.exp(q_t * F32(-1.0 / lighting.fog_m))
        flat = np.flatnonzero(flat_mask)
        emissive = boxes.emissive[hit[flat]] if len(flat) else None
        n_pix = len(uniform_pix)
        out = []
        for c in range(3):
            shaded = albedo[c] * np.take(light_table[:, c], q_cls)
            if fog_keep is not None:
                fog = F32(lighting.fog_rgb[c])
                shaded = fog + fog_keep * (shaded - fog)
            per_sample = np.zeros(len(t_best), F32)
            per_sample[samples] = shaded[n_pix:]
            if emissive is not None:
                per_sample[flat] = emissive[:, c]
            image = layout.resolve(per_sample)  # non-uniform pixels: mean of their samples
            pixels = np.zeros(n_tiles * per_tile, F32)
            pixels[uniform_pix] = shaded[:n_pix]
            image += layout.resolve_pixels(pixels)
            out.append(image)
        return out

    def _tag_fractions(self, boxes: Boxes, hit: np.ndarray) -> dict[int, float]:
        active = self.layout.active
        total = max(int(active.sum()), 1)
        on_box = hit[active & (hit >= 0)]
        counts = np.bincount(boxes.tag[on_box], minlength=1)
        return {int(t): float(c) / total for t, c in enumerate(counts) if t and c}


_CORNER_BITS = [(i & 1, (i >> 1) & 1, (i >> 2) & 1) for i in range(8)]

# For a face on axis a: the world axis along texture columns (u) and rows (v); whether u
# runs against its axis (so that a face reads left to right from outside).
_U_AXIS = (1, 0, 0)
_V_AXIS = (2, 2, 1)
_FLIP_U = (True, False, False, True, False, False)


def _lod(t, log2_spacing, texels_per_m, cos) -> np.ndarray:
    """log2 of a sample's footprint in texels; 1/sqrt(cos) widens it at grazing angles."""
    footprint = np.log2(np.maximum(t, F32(1e-6))) + log2_spacing + np.log2(texels_per_m)
    return footprint - F32(0.5) * np.log2(np.maximum(np.abs(cos), F32(0.02)))
