"""The objects of the tactile tasks: height maps that the sensor touches, made from digit images, polygons or meshes.

A user's mesh (or a generated polygon, extruded) becomes a ``trimesh.Trimesh`` standing on z = 0 and is rasterized
from above into a height map (a z-buffer over its upward-facing triangles). Digit images take a shorter way to the
same result, the way tactile-mnist's MNIST 3D meshes look: each digit is scaled to a size of its own, and the
strokes' smoothed centre lines become round tubes lying on the plate, whose top view and volume are computed exactly from a
distance transform (:func:`tube_height_map`). The sensor then only crops height maps (see
:mod:`apple_envs.tactile.sensor`), which is what makes a touch cost microseconds instead of an OpenGL render.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import shapely
import trimesh
from shapely.geometry.base import BaseGeometry

HEIGHT_MAP_RESOLUTION = 5e-4  # metres per height-map pixel, finer than the 0.59 mm pixels of a 32x32 GelSight image
MAX_OBJECT_SIZE = 1.0  # metres: a larger mesh is a units mistake (a 100 m mesh would need a 149 GiB height map)
HEIGHT_LEVELS = 255  # height maps are stored as uint8 levels of a per-object height scale
CACHE_VERSION = 2  # bump when the pipeline changes what it builds, so that old caches are not trusted
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb")


# ------------------------------------------------------------------------------------------------------ object sets
@dataclass
class ObjectSet:
    """Objects as height maps, with what the tasks need to know about each.

    The object frame of map ``k`` has its origin at the map's centre, x along the columns and y against the rows (up
    in the top view), and z = 0 on the plate.

    :param height_maps: ``n`` arrays ``(H_k, W_k)`` of uint8 height levels.
    :param height_scales: ``(n,)`` metres per level.
    :param labels: ``(n,)`` integer class of each object (0 where the task has no classes).
    :param volumes: ``(n,)`` mesh volumes in m^3.
    :param resolution: Metres per height-map pixel.
    """

    height_maps: list[np.ndarray]
    height_scales: np.ndarray
    labels: np.ndarray
    volumes: np.ndarray
    resolution: float = HEIGHT_MAP_RESOLUTION
    class_names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.height_maps)

    def __post_init__(self) -> None:
        if len(self.height_maps) == 0:
            raise ValueError("An ObjectSet needs at least one object.")
        if not (len(self.height_scales) == len(self.labels) == len(self.volumes) == len(self.height_maps)):
            raise ValueError("height_maps, height_scales, labels and volumes must have one entry per object.")
        labels = np.asarray(self.labels)
        if self.class_names and (
            not np.issubdtype(labels.dtype, np.integer) or labels.min() < 0 or labels.max() >= len(self.class_names)
        ):
            raise ValueError(
                f"The labels must be class indices 0..{len(self.class_names) - 1} (one per class name), got "
                f"{labels.dtype} values {labels.min()}..{labels.max()}."
            )

    def heights(self, index: int) -> np.ndarray:
        """Height map ``index`` in metres, float32."""
        return self.height_maps[index].astype(np.float32) * np.float32(self.height_scales[index])

    def half_extents(self, index: int) -> np.ndarray:
        """``(x, y)`` half-size of the object's footprint in metres (the map's occupied box, about its centre)."""
        occupied = self.height_maps[index] > 0
        rows, cols = np.flatnonzero(occupied.any(axis=1)), np.flatnonzero(occupied.any(axis=0))
        h, w = occupied.shape
        half_x = max(abs(cols[0] - (w - 1) / 2), abs(cols[-1] - (w - 1) / 2)) + 0.5
        half_y = max(abs(rows[0] - (h - 1) / 2), abs(rows[-1] - (h - 1) / 2)) + 0.5
        return np.array([half_x, half_y]) * self.resolution

    def subset(self, indices: np.ndarray) -> ObjectSet:
        return ObjectSet(
            [self.height_maps[i] for i in indices],
            self.height_scales[indices],
            self.labels[indices],
            self.volumes[indices],
            self.resolution,
            self.class_names,
        )

    # ------------------------------------------------------------------------------------------------ persistence
    def save(self, path: Path) -> None:
        """Write the set as one ``.npz``, atomically (a reader never sees half a file)."""
        shapes = np.array([m.shape for m in self.height_maps], dtype=np.int64)
        temporary = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
        np.savez_compressed(
            temporary,
            version=CACHE_VERSION,
            pixels=np.concatenate([m.ravel() for m in self.height_maps]),
            shapes=shapes,
            height_scales=self.height_scales,
            labels=self.labels,
            volumes=self.volumes,
            resolution=self.resolution,
            class_names=np.array(self.class_names, dtype=str),
        )
        os.replace(temporary, path)

    @classmethod
    def load(cls, path: Path) -> ObjectSet:
        """Read a set written by :meth:`save`; raises ``ValueError`` for a file of another version or a broken one."""
        try:
            with np.load(path, allow_pickle=False) as data:
                if int(data["version"]) != CACHE_VERSION:
                    raise ValueError(f"{path} holds cache version {int(data['version'])}, expected {CACHE_VERSION}.")
                pixels, shapes = data["pixels"], data["shapes"]
                if shapes.ndim != 2 or shapes.shape[1:] != (2,) or len(shapes) == 0 or np.any(shapes <= 0):
                    raise ValueError(f"{path}: the shapes array is malformed ({shapes.shape}), expected (n, 2) sizes.")
                ends = np.cumsum(shapes[:, 0] * shapes[:, 1])
                if pixels.dtype != np.uint8 or len(pixels) != ends[-1]:
                    raise ValueError(f"{path}: the height maps do not match their shapes.")
                maps = [m.reshape(s) for m, s in zip(np.split(pixels, ends[:-1]), shapes, strict=False)]
                return cls(
                    maps,
                    data["height_scales"],
                    data["labels"],
                    data["volumes"],
                    float(data["resolution"]),
                    [str(name) for name in data["class_names"]],
                )
        except (OSError, KeyError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as error:
            raise ValueError(f"Could not read the object cache {path}: {error}") from error


def cache_dir() -> Path:
    """``$APPLE_ENVS_CACHE``, or ``~/.cache/apple_envs``; a subfolder per cache version."""
    root = Path(os.environ.get("APPLE_ENVS_CACHE", Path.home() / ".cache" / "apple_envs"))
    return root / f"v{CACHE_VERSION}"


_LOADED: dict[tuple[Path, str], ObjectSet] = {}  # sets already in memory: envs only read them, so they can share


def cached_object_set(key: str, build: Callable[[], ObjectSet]) -> ObjectSet:
    """The object set named ``key`` from the disk cache, or built (and cached) when it is missing or unreadable."""
    path = cache_dir() / f"{hashlib.sha1(key.encode()).hexdigest()[:16]}.npz"
    if (path, key) in _LOADED:
        return _LOADED[path, key]
    objects = None
    if path.exists():
        try:
            objects = ObjectSet.load(path)
        except ValueError:
            pass  # a corrupt or foreign file: rebuild it rather than trust it
    if objects is None:
        # Building takes seconds to minutes (thousands of meshes); say so, as it happens once per cache folder.
        print(f"apple_envs: building the objects of {key.split('|', 1)[0]!r} into {path.parent} (once) ...",
              file=sys.stderr, flush=True)
        start = time.perf_counter()
        objects = build()
        _save_quietly(objects, path)
        print(f"apple_envs: built {len(objects)} objects in {time.perf_counter() - start:.0f} s.", file=sys.stderr,
              flush=True)
    _LOADED[path, key] = objects
    return objects


def _save_quietly(objects: ObjectSet, path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        objects.save(path)
    except OSError:
        pass  # a read-only home still trains, it just rebuilds next time


# ------------------------------------------------------------------------------------------------- mesh -> height map
def rasterize_height_map(mesh: trimesh.Trimesh, resolution: float = HEIGHT_MAP_RESOLUTION) -> np.ndarray:
    """The top view of ``mesh`` as a float32 height map (metres), centred on its footprint's bounding box.

    A z-buffer over the upward-facing triangles: each pixel centre takes the highest surface above it, and pixels that
    no triangle covers are 0 (the plate). The mesh must stand on z = 0 (see :func:`stand_on_plate`).
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    triangles = vertices[np.asarray(mesh.faces)]
    upward = np.asarray(mesh.face_normals)[:, 2] > 1e-6
    triangles = triangles[upward]
    low, high = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    center = (low + high) / 2
    # An odd size puts a pixel centre exactly on the object frame's origin.
    width, height = (2 * np.ceil((high - low) / 2 / resolution + 1) + 1).astype(int)
    heights = np.zeros((height, width), dtype=np.float32)
    # Pixel (row, col) centre in the object frame: x = (col - (w-1)/2) r, y = ((h-1)/2 - row) r.
    cols = (triangles[..., 0] - center[0]) / resolution + (width - 1) / 2
    rows = (height - 1) / 2 - (triangles[..., 1] - center[1]) / resolution
    for (c0, c1, c2), (r0, r1, r2), (z0, z1, z2) in zip(cols, rows, triangles[..., 2], strict=False):
        col_range = np.arange(max(int(np.ceil(min(c0, c1, c2))), 0), min(int(np.floor(max(c0, c1, c2))), width - 1) + 1)
        row_range = np.arange(max(int(np.ceil(min(r0, r1, r2))), 0), min(int(np.floor(max(r0, r1, r2))), height - 1) + 1)
        if len(col_range) == 0 or len(row_range) == 0:
            continue
        cc, rr = np.meshgrid(col_range, row_range)
        determinant = (r1 - r2) * (c0 - c2) + (c2 - c1) * (r0 - r2)
        if abs(determinant) < 1e-12:
            continue
        w0 = ((r1 - r2) * (cc - c2) + (c2 - c1) * (rr - r2)) / determinant
        w1 = ((r2 - r0) * (cc - c2) + (c0 - c2) * (rr - r2)) / determinant
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        z = w0 * z0 + w1 * z1 + w2 * z2
        region = heights[row_range[0] : row_range[-1] + 1, col_range[0] : col_range[-1] + 1]
        np.maximum(region, np.where(inside, z, 0.0).astype(np.float32), out=region)
    return heights


def quantize(heights: np.ndarray) -> tuple[np.ndarray, float]:
    """Float heights (metres) -> uint8 levels and the metres per level."""
    top = float(heights.max())
    if top <= 0:
        raise ValueError("The object has no height above the plate; a tactile sensor cannot feel it.")
    scale = top / HEIGHT_LEVELS
    return np.round(heights / scale).astype(np.uint8), scale


def stand_on_plate(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh translated so that its lowest point is on z = 0 and its footprint is centred on the origin."""
    mesh = mesh.copy()
    low, high = mesh.bounds
    mesh.apply_translation([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
    return mesh


def extrude(geometry: BaseGeometry, height: float) -> trimesh.Trimesh:
    """A (multi)polygon extruded from z = 0 to ``height`` as one watertight mesh."""
    polygons = list(getattr(geometry, "geoms", [geometry]))
    meshes = [trimesh.creation.extrude_polygon(polygon, height) for polygon in polygons if polygon.area > 0]
    if not meshes:
        raise ValueError("Nothing to extrude: the geometry is empty.")
    mesh = trimesh.util.concatenate(meshes)
    if not isinstance(mesh, trimesh.Trimesh):  # concatenate returns a Trimesh for a list of them
        raise TypeError(f"Extruding gave a {type(mesh).__name__}, not a mesh.")
    return mesh


def mesh_object_set(
    meshes: list[trimesh.Trimesh], labels: np.ndarray, class_names: list[str] | None = None,
    resolution: float = HEIGHT_MAP_RESOLUTION,
) -> ObjectSet:
    """Rasterize meshes (standing on the plate) into an :class:`ObjectSet`."""
    maps, scales = zip(*(quantize(rasterize_height_map(stand_on_plate(m), resolution)) for m in meshes), strict=False)
    volumes = np.array([abs(m.volume) for m in meshes])
    return ObjectSet(list(maps), np.array(scales), np.asarray(labels, dtype=np.int64), volumes, resolution,
                     list(class_names or []))


# ------------------------------------------------------------------------------------------------ digits as tubes
def digit_skeleton(image: np.ndarray, upsample: int = 280) -> BaseGeometry:
    """The centre lines of a grey-level digit's strokes, in frame units (the image's side is 1, y up, origin at the
    frame's centre).

    The image is upsampled to ``upsample`` pixels a side (cubic), smoothed by half a source pixel and thresholded at
    0.45 of its peak, so that the outline is smooth rather than the source's pixel staircase; its skeleton
    (scikit-image) is merged into polylines and simplified to a third of an upsampled pixel.
    """
    from skimage.morphology import skeletonize

    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 2 or image.shape[0] != image.shape[1] or image.max() <= 0:
        raise ValueError(f"A digit image must be a non-empty square 2D array, got shape {image.shape}.")
    scale = upsample / image.shape[0]
    large = cv2.resize(image / image.max(), (upsample, upsample), interpolation=cv2.INTER_CUBIC)
    large = cv2.GaussianBlur(large, (0, 0), sigmaX=scale / 2)
    skeleton = skeletonize(large > 0.45 * large.max())
    if np.count_nonzero(skeleton) < 2:
        raise ValueError("The digit image has too little ink to draw a stroke from.")
    # Join every pair of 8-neighbouring skeleton pixels; merged into long polylines and simplified, the skeleton
    # loses its pixel staircase. The pairs come from shifted copies of the skeleton, as arrays: a digit has
    # hundreds of them, and made one by one in Python they took 40% of building its object.
    padded = np.pad(skeleton, 1)
    segments = []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        rows, cols = np.nonzero(skeleton & padded[1 + dr : 1 + dr + upsample, 1 + dc : 1 + dc + upsample])
        segments.append(np.stack([np.stack([cols, -rows], -1), np.stack([cols + dc, -(rows + dr)], -1)], 1))
    pairs = shapely.linestrings(np.concatenate(segments).astype(np.float64))
    lines = shapely.line_merge(shapely.multilinestrings(pairs)).simplify(1.0 / 3.0)
    centre = (upsample - 1) / 2
    lines = shapely.affinity.translate(lines, -centre, centre)
    return shapely.affinity.scale(lines, 1.0 / upsample, 1.0 / upsample, origin=(0, 0))


def tube_height_map(
    lines: BaseGeometry, radius: float, resolution: float = HEIGHT_MAP_RESOLUTION, supersample: int = 2
) -> tuple[np.ndarray, float]:
    """Round tubes of ``radius`` lying on the plate along ``lines`` (metres): their top view and their volume.

    A point at distance ``s < radius`` from the nearest centre line is covered from ``radius - sqrt(radius^2 - s^2)``
    to ``radius + sqrt(radius^2 - s^2)``: every tube's axis lies at the height ``radius``, so where tubes meet their
    union's vertical extent is that of the nearest axis. The distance comes from OpenCV's exact Euclidean distance
    transform on a grid ``supersample`` times finer than the map, which is then area-averaged to ``resolution``.

    :return: The height map (float32 metres, centred on the footprint's bounding box) and the volume in m^3.
    """
    fine = resolution / supersample
    min_x, min_y, max_x, max_y = lines.bounds
    # An odd number of map pixels puts a pixel centre on the frame's origin (the footprint's centre).
    half_cells = np.ceil((np.array([max_x - min_x, max_y - min_y]) / 2 + radius) / resolution) + 1
    cols, rows = ((2 * half_cells + 1) * supersample).astype(int)
    centre = np.array([(min_x + max_x) / 2, (min_y + max_y) / 2])
    drawn = np.full((rows, cols), 255, dtype=np.uint8)
    sub_pixel_bits = 4
    for line in getattr(lines, "geoms", [lines]):
        xy = np.asarray(line.coords)[:, :2] - centre
        pixels = np.stack([xy[:, 0] / fine + (cols - 1) / 2, (rows - 1) / 2 - xy[:, 1] / fine], axis=-1)
        cv2.polylines(drawn, [np.round(pixels * 2**sub_pixel_bits).astype(np.int32)], False, 0, 1, cv2.LINE_8,
                      sub_pixel_bits)
    distance = cv2.distanceTransform(drawn, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * fine
    half_chord = np.sqrt(np.maximum(radius**2 - distance.astype(np.float64) ** 2, 0.0))
    volume = float(2.0 * half_chord.sum() * fine**2)
    top = np.where(distance < radius, radius + half_chord, 0.0).astype(np.float32)
    heights = cv2.resize(top, (cols // supersample, rows // supersample), interpolation=cv2.INTER_AREA)
    return heights, volume


@dataclass(frozen=True)
class DigitStyle:
    """How a digit image becomes a 3D digit, after tactile-mnist's MNIST 3D meshes (``docs/fidelity.md`` rows
    16-16c give each value's source).

    Each digit keeps its image's shape and gets a size of its own: its larger side (centre lines and tube) is drawn
    from a log-normal distribution and capped at ``max_size``. MNIST normalizes every digit's larger side to 20 of its
    28 pixels, which tactile-mnist's high-resolution variant does not: in their episodes' 3-D view the larger side
    varies over 3-10 cm, median 5.3 cm, log-standard deviation 0.29 (20 episodes, ``benchmarks/touch_statistics.py``).

    :param size_median: Median of the digits' larger side, in metres.
    :param size_log_std: Standard deviation of the larger side's logarithm.
    :param max_size: Largest larger side, in metres (tactile-mnist: "scaled to fit in a 10 x 10 cm square").
    :param tube_radius: Radius of the round strokes, in metres, which lie on the plate (tactile-mnist's depth images:
        a top radius of about 3.6 mm, a 7 mm contact band).
    """

    size_median: float = 0.053
    size_log_std: float = 0.29
    max_size: float = 0.10
    tube_radius: float = 0.0036

    def __post_init__(self) -> None:
        if not (0 < 4 * self.tube_radius < self.size_median <= self.max_size <= MAX_OBJECT_SIZE
                and self.size_log_std >= 0):
            raise ValueError(
                "DigitStyle needs 0 < 4 * tube_radius < size_median <= max_size <= "
                f"{MAX_OBJECT_SIZE} m and size_log_std >= 0, got size_median={self.size_median}, "
                f"max_size={self.max_size}, tube_radius={self.tube_radius}, size_log_std={self.size_log_std} "
                "(metres, e.g. 0.053, 0.10, 0.0036 and 0.29)."
            )

    def key(self) -> str:
        return f"tube-{self.size_median}-{self.size_log_std}-{self.max_size}-{self.tube_radius}"

    def sizes(self, count: int, seed: int) -> np.ndarray:
        """The larger sides of ``count`` digits, in metres."""
        draws = self.size_median * np.exp(self.size_log_std * np.random.default_rng(seed).standard_normal(count))
        return np.clip(draws, 4 * self.tube_radius, self.max_size)


def digit_object_set(images: np.ndarray, labels: np.ndarray, style: DigitStyle, seed: int = 0) -> ObjectSet:
    """3D digits (round tubes along the strokes, on the plate) from grey-level images, sized by ``style``."""
    maps, scales, volumes = [], [], []
    for image, size in zip(images, style.sizes(len(images), seed), strict=True):
        lines = digit_skeleton(image)
        min_x, min_y, max_x, max_y = lines.bounds
        factor = (size - 2 * style.tube_radius) / max(max_x - min_x, max_y - min_y)
        heights, volume = tube_height_map(shapely.affinity.scale(lines, factor, factor, origin=(0, 0)),
                                          style.tube_radius)
        levels, scale = quantize(heights)
        maps.append(levels)
        scales.append(scale)
        volumes.append(volume)
    return ObjectSet(maps, np.array(scales), np.asarray(labels, dtype=np.int64), np.array(volumes),
                     HEIGHT_MAP_RESOLUTION, [str(d) for d in range(10)])


WRENCH_LENGTH = 0.24


def wrench_mesh(length: float = WRENCH_LENGTH, thickness: float = 0.006) -> trimesh.Trimesh:
    """A flat open-end/ring wrench ``length`` long: a handle, an open jaw towards +x and a ring towards -x.

    The heads are placed so that the footprint's bounding box, whose centre is the object frame's origin (and so the
    pose that Toolbox asks for), is centred on the handle; the jaw's opening and the ring's hole tell the ends apart.
    """
    head_radius = 0.085 * length
    opening_half_width = 0.4 * head_radius
    jaw_tip = head_radius * np.sqrt(1.0 - (opening_half_width / head_radius) ** 2)  # how far the jaw's tips reach
    jaw_center, ring_center = length / 2 - jaw_tip, -(length / 2 - head_radius)
    handle = shapely.box(ring_center, -0.03 * length, jaw_center, 0.03 * length)
    ring_disc = shapely.Point(ring_center, 0)
    ring = ring_disc.buffer(head_radius).difference(ring_disc.buffer(0.45 * head_radius))
    opening = shapely.box(jaw_center - 0.2 * head_radius, -opening_half_width, length, opening_half_width)
    jaw = shapely.Point(jaw_center, 0).buffer(head_radius).difference(opening)
    return extrude(shapely.unary_union([handle, ring, jaw]), thickness)
