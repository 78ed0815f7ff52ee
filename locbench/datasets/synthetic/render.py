"""A ray caster for worlds of axis-aligned boxes, planes and a sky.

This module holds the data: the rays of a camera tile by tile (:class:`RayLayout`,
computed once per camera), the boxes, the texture atlas; the per-frame work is one
compiled loop over the tiles (:func:`locbench.datasets.synthetic.kernels.render_tiles`,
numba). How it samples, shades and culls: docs/datasets.md, "The built-in synthetic
world".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from locbench.cameras import Camera, EquidistantFisheyeCamera
from locbench.geometry import Pose

TILE = 16  # pixels per tile side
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
        tile_active: (T,) bool: the tile has a valid sample.
        tile_planes_cam, tile_plane_slack: (T, 4, 3) and (T, 4), see :meth:`_tile_planes`.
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
        self.tile_planes_cam, self.tile_plane_slack = self._tile_planes(tile_rays, tile_valid)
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
        atlas = geometry.atlas
        self._atlas = (atlas.data, atlas.level_base, atlas.level_width,
                       atlas.x0, atlas.y0, atlas.width, atlas.height)  # fmt: skip
        planes = np.zeros((2, 7))
        for q, plane in enumerate((geometry.ground, geometry.ceiling)):
            if plane is not None:
                planes[q] = (1.0, plane.height, plane.tex, *plane.origin, *plane.size)
        self._planes = planes
        self._rays = np.stack(self.layout.rays)  # (3, M) float32

    def render(
        self, cam_from_world: Pose, lighting: Lighting, extra: Boxes | None = None
    ) -> RenderResult:
        """Render one frame; ``extra`` boxes (dynamic objects, markers) join the world."""
        from locbench.datasets.synthetic.kernels import render_tiles

        geometry, layout = self.geometry, self.layout
        boxes = geometry.boxes
        if extra is not None and len(extra):
            boxes = Boxes.concat(boxes, extra)
        # A fresh writable copy: a frozen pose's read-only R would give the kernel a
        # second signature, compiled (about 40 s) and cached again.
        rotation = np.array(cam_from_world.R, np.float64, order="C")
        origin = np.ascontiguousarray(cam_from_world.centre, np.float64)
        # Boxes front to back by the distance to their nearest point; a ray stops
        # testing at the first box farther than its current hit.
        nearest = np.linalg.norm(
            np.maximum(np.maximum(boxes.lo - origin, origin - boxes.hi), 0.0), axis=1
        )
        order = np.argsort(nearest, kind="stable")
        tags = boxes.tag[order].astype(np.int64)
        n_tags = int(tags.max()) + 1 if len(tags) else 1
        tag_counts = np.zeros((len(layout.tile_active), n_tags), np.int64)
        # Tile planes to the world frame: n_world = R^T n_cam.
        tile_planes = np.ascontiguousarray(layout.tile_planes_cam @ rotation)
        light_table = _light_table(lighting)
        image = np.zeros((self.camera.height, self.camera.width, 3), F32)
        render_tiles(
            self._rays, layout.valid, layout.log2_spacing, tile_planes,
            layout.tile_plane_slack, layout.tile_active, rotation, origin,
            np.ascontiguousarray(boxes.lo[order]), np.ascontiguousarray(boxes.hi[order]),
            nearest[order], np.ascontiguousarray(boxes.face_tex[order]),
            boxes.emissive[order].astype(np.float64), tags, self._planes,
            int(geometry.sky_tex), self._atlas, light_table, float(lighting.fog_m),
            np.asarray(lighting.fog_rgb, np.float64), layout.supersample, TILE,
            layout.tiles_x, self.camera.width, self.camera.height, image, tag_counts,
        )  # fmt: skip
        total = max(int(layout.valid.sum()), 1)
        counts = tag_counts.sum(axis=0)
        fractions = {int(t): float(c) / total for t, c in enumerate(counts) if t and c}
        return RenderResult(image, layout.coverage, fractions)


def _light_table(lighting: Lighting) -> np.ndarray:
    """(9, 3) light per surface class: box faces -x, +x, -y, +y, -z, +z, ground, ceiling, sky."""
    sun = np.asarray(lighting.sun_dir, np.float64)
    normals = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1],
                        [0, 0, 1], [0, 0, -1]], np.float64)  # fmt: skip
    table = np.asarray(lighting.ambient_rgb, np.float64) + np.maximum(normals @ sun, 0.0)[
        :, None
    ] * np.asarray(lighting.sun_rgb, np.float64)
    # Rounded through float32 as the lighting always was, so frames keep their colours.
    return np.vstack([table, lighting.sky_rgb]).astype(F32).astype(np.float64)
