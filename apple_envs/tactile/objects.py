"""The objects of the tactile tasks: 2.5D trimesh meshes, rasterized once into height maps that the sensor touches.

Every object goes through one pipeline: a source (a digit image, a polygon, or a user's mesh) becomes a
``trimesh.Trimesh`` standing on z = 0, and the mesh is rasterized from above into a height map (a z-buffer over its
upward-facing triangles). The sensor then only crops height maps (see :mod:`apple_envs.tactile.sensor`), which is what
makes a touch cost microseconds instead of an OpenGL render.

Digit images (scikit-learn's 8x8 digits, or MNIST's 28x28 from IDX files) become strokes of a chosen width: the
upsampled, smoothed digit is skeletonized, and the skeleton is redrawn as a buffered polyline, so that a 10 cm digit
has strokes of about 1 cm as MNIST's have, not the blobs that thresholding an 8x8 image gives.
"""

from __future__ import annotations

import gzip
import hashlib
import math
import os
import struct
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
from shapely.geometry import MultiLineString
from shapely.geometry.base import BaseGeometry

HEIGHT_MAP_RESOLUTION = 5e-4  # metres per height-map pixel, finer than the 0.59 mm pixels of a 32x32 GelSight image
MAX_OBJECT_SIZE = 1.0  # metres: a larger mesh is a units mistake (a 100 m mesh would need a 149 GiB height map)
HEIGHT_LEVELS = 255  # height maps are stored as uint8 levels of a per-object height scale
CACHE_VERSION = 1  # bump when the pipeline changes what it builds, so that old caches are not trusted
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


# ---------------------------------------------------------------------------------------------- digits as strokes
def stroke_geometry(image: np.ndarray, size: float, stroke_width: float, upsample: int = 64) -> BaseGeometry:
    """A grey-level digit image redrawn as strokes: a polygon about the origin whose larger side is ``size`` metres.

    The image is upsampled to ``upsample`` pixels, smoothed and thresholded, and its skeleton (scikit-image) is
    redrawn as a polyline buffered to ``stroke_width``.
    """
    from skimage.morphology import skeletonize

    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 2 or image.max() <= 0:
        raise ValueError(f"A digit image must be a non-empty 2D array, got shape {image.shape}.")
    scale = upsample / max(image.shape)
    large = cv2.resize(image / image.max(), None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    large = cv2.GaussianBlur(large, (0, 0), sigmaX=upsample / 40)
    skeleton = skeletonize(large > 0.45 * large.max())
    rows, cols = np.nonzero(skeleton)
    if len(rows) < 2:
        raise ValueError("The digit image has too little ink to draw a stroke from.")
    # Join every pair of 8-neighbouring skeleton pixels; the buffer of the segments is the stroke.
    pixel = {(r, c) for r, c in zip(rows, cols, strict=False)}
    segments = [
        ((c, -r), (c + dc, -(r + dr)))
        for r, c in pixel
        for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1))
        if (r + dr, c + dc) in pixel
    ]
    # Merged into long polylines and simplified to sub-pixel tolerance, the skeleton loses its pixel staircase (and
    # buffers in a millisecond instead of unioning thousands of tiny segments).
    lines = shapely.line_merge(MultiLineString(segments)).simplify(0.7) if segments else shapely.Point(cols[0], -rows[0])
    (min_x, min_y, max_x, max_y) = lines.bounds
    extent = max(max_x - min_x, max_y - min_y, 1.0)
    # Scale so that the drawn digit (skeleton plus stroke) has ``size`` as its larger side.
    factor = (size - stroke_width) / extent
    lines = shapely.affinity.translate(lines, -(min_x + max_x) / 2, -(min_y + max_y) / 2)
    lines = shapely.affinity.scale(lines, factor, factor, origin=(0, 0))
    return lines.buffer(stroke_width / 2, quad_segs=4).simplify(stroke_width / 20)


@dataclass(frozen=True)
class DigitStyle:
    """The ranges that each digit's random size, stroke width and extrusion height are drawn from (metres).

    :param size: Larger side of the digit (the paper: up to 10 cm).
    :param stroke_width: Stroke width (MNIST's strokes at 10 cm are about 1 cm).
    :param height: Extrusion height above the plate.
    """

    size: tuple[float, float] = (0.08, 0.10)
    stroke_width: tuple[float, float] = (0.008, 0.012)
    height: tuple[float, float] = (0.004, 0.004)

    def key(self) -> str:
        return f"{self.size}-{self.stroke_width}-{self.height}"


def digit_object_set(images: np.ndarray, labels: np.ndarray, style: DigitStyle, seed: int) -> ObjectSet:
    """3D digits (strokes extruded on the plate) from grey-level images, with a style drawn per digit."""
    rng = np.random.default_rng(seed)
    meshes = []
    for image in images:
        size, stroke, height = (rng.uniform(*r) for r in (style.size, style.stroke_width, style.height))
        meshes.append(extrude(stroke_geometry(image, size, stroke), height))
    return mesh_object_set(meshes, labels, [str(d) for d in range(10)])


# ----------------------------------------------------------------------------------------------------- digit sources
SKLEARN_TEST_SIZE = 297  # the last 297 of scikit-learn's 1,797 digits (about a sixth) are held out


def sklearn_digits(split: str) -> tuple[np.ndarray, np.ndarray]:
    """scikit-learn's embedded 8x8 digits (no download): ``(images (n, 8, 8), labels (n,))`` of the split."""
    from sklearn.datasets import load_digits

    digits = load_digits()
    images, labels = digits.images.astype(np.float32), digits.target.astype(np.int64)
    cut = len(images) - SKLEARN_TEST_SIZE
    if split == "train":
        return images[:cut], labels[:cut]
    if split == "test":
        return images[cut:], labels[cut:]
    raise ValueError(f"split must be 'train' or 'test', got {split!r}.")


IDX_DTYPES: dict[int, np.dtype] = {
    code: np.dtype(name) for code, name in ((0x08, "u1"), (0x09, "i1"), (0x0B, ">i2"), (0x0C, ">i4"), (0x0D, ">f4"),
                                            (0x0E, ">f8"))
}
MNIST_FILES = {
    "train": ("train-images-idx3-ubyte", "train-labels-idx1-ubyte"),
    "test": ("t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte"),
}


def read_idx(path: str | os.PathLike) -> np.ndarray:
    """Read an IDX file (the format of the MNIST files), gzipped or not.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the file for one that is not IDX.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; expected an IDX file such as MNIST's train-images-idx3-ubyte.")
    with path.open("rb") as raw:
        gzipped = raw.read(2) == b"\x1f\x8b"
    try:
        with (gzip.open(path, "rb") if gzipped else path.open("rb")) as file:
            data = file.read()
    except (OSError, EOFError) as error:
        raise ValueError(f"{path} is not a readable gzip file: {error}") from error
    expected = "expected the IDX format: 2 zero bytes, a type byte, a dimension count, big-endian int32 sizes, data"
    if len(data) < 4 or data[0] != 0 or data[1] != 0 or data[2] not in IDX_DTYPES:
        raise ValueError(f"{path} is not an IDX file ({expected}).")
    dtype, dims = IDX_DTYPES[data[2]], data[3]
    header = 4 + 4 * dims
    if len(data) < header:
        raise ValueError(f"{path} is truncated in its header ({expected}).")
    shape = struct.unpack(f">{dims}I", data[4:header])
    count = math.prod(shape) if dims else 0  # Python's int: exact for any header
    if len(data) != header + count * dtype.itemsize:
        raise ValueError(
            f"{path} holds {len(data) - header} data bytes, but its header announces shape {shape} of {dtype} "
            f"({count * dtype.itemsize} bytes); the file is truncated or corrupt."
        )
    return np.frombuffer(data, dtype=dtype, offset=header).reshape(shape).astype(dtype.newbyteorder("="))


def write_idx(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write ``array`` as an IDX file (the inverse of :func:`read_idx`), gzipped when ``path`` ends in ``.gz``.

    The IDX type follows the array's dtype (uint8 for MNIST's images and labels); the file appears atomically.
    """
    path = Path(path)
    codes = {dtype.newbyteorder("="): code for code, dtype in IDX_DTYPES.items()}
    if array.dtype not in codes:
        raise ValueError(f"IDX has no type for {array.dtype}; use one of {sorted(str(d) for d in codes)}.")
    big_endian = array.astype(IDX_DTYPES[codes[array.dtype]], copy=False)
    data = struct.pack(">BBBB", 0, 0, codes[array.dtype], array.ndim) + struct.pack(f">{array.ndim}I", *array.shape)
    data += np.ascontiguousarray(big_endian).tobytes()
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_bytes(gzip.compress(data) if path.suffix == ".gz" else data)
    temporary.replace(path)


def _find(folder: Path, name: str) -> Path:
    for candidate in (folder / name, folder / f"{name}.gz"):
        if candidate.exists():
            return candidate
    # MNIST mirrors name the files with a dot: train-images.idx3-ubyte
    for candidate in (folder / name.replace("-idx", ".idx"), folder / f"{name.replace('-idx', '.idx')}.gz"):
        if candidate.exists():
            return candidate
    raise FileNotFoundError(f"{folder} has no {name} (or {name}.gz); put MNIST's IDX files there.")


def mnist_idx_digits(folder: str | os.PathLike, split: str) -> tuple[np.ndarray, np.ndarray]:
    """MNIST from its IDX files in ``folder``: ``(images (n, 28, 28), labels (n,))`` of the split."""
    if split not in MNIST_FILES:
        raise ValueError(f"split must be 'train' or 'test', got {split!r}.")
    folder = Path(folder)
    image_path, label_path = (_find(folder, name) for name in MNIST_FILES[split])
    images, labels = read_idx(image_path), read_idx(label_path)
    if images.ndim != 3:
        raise ValueError(f"{image_path} must hold images of shape (n, rows, cols), got {images.shape}.")
    if labels.shape != (len(images),):
        raise ValueError(f"{label_path} holds {labels.shape} labels for the {len(images)} images of {image_path}.")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"{label_path} holds {labels.dtype} labels; MNIST's are unsigned bytes (IDX type 0x08).")
    outside = np.flatnonzero((labels < 0) | (labels > 9))
    if len(outside):
        raise ValueError(
            f"{label_path} holds labels outside the digits 0..9 (e.g. {labels[outside[0]]} at index {outside[0]}, "
            f"{len(outside)} in all); the file is not MNIST's or is corrupt."
        )
    blank = np.flatnonzero(images.reshape(len(images), -1).max(axis=1) <= 0)
    if len(blank):
        raise ValueError(
            f"{image_path} holds {len(blank)} blank images (all pixels 0, first at index {blank[0]}): there is no "
            "stroke to turn into an object; the file is corrupt or not MNIST's."
        )
    return images.astype(np.float32), labels.astype(np.int64)


def _check_stl(path: Path) -> None:
    """Refuse a binary STL whose size does not match its triangle count (trimesh's own error would not say so)."""
    with path.open("rb") as file:
        head = file.read(84)
    size = path.stat().st_size
    if head[:5].lower() == b"solid" and b"facet" in path.read_bytes()[:1024].lower():
        return  # ASCII STL: trimesh parses and checks it
    if len(head) < 84:
        raise ValueError(f"{path} is not an STL file: {size} bytes, shorter than a binary STL's 84-byte header.")
    triangles = struct.unpack("<I", head[80:84])[0]
    if size != 84 + 50 * triangles:
        raise ValueError(
            f"{path} is a broken binary STL: its header announces {triangles} triangles ({84 + 50 * triangles} "
            f"bytes), but the file has {size} bytes; it is truncated or not an STL."
        )


def load_mesh_folder(folder: str | os.PathLike, units: float = 1e-3) -> tuple[list[trimesh.Trimesh], np.ndarray, list[str]]:
    """Meshes from a folder with one subfolder per class (``folder/<class>/*.stl``, OBJ, PLY, ...).

    :param units: Metres per mesh unit (1e-3: the meshes are in millimetres, as most STL files are).
    :return: The meshes, their class indices and the class names (the sorted subfolder names).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder; expected one subfolder of meshes per class.")
    class_names = sorted(p.name for p in folder.iterdir() if p.is_dir())
    meshes, labels = [], []
    for label, name in enumerate(class_names):
        for path in sorted((folder / name).iterdir()):
            if path.suffix.lower() not in MESH_SUFFIXES:
                continue
            if path.suffix.lower() == ".stl":
                _check_stl(path)
            try:
                # Unprocessed first: trimesh's processing drops non-finite vertices silently.
                mesh = trimesh.load_mesh(path, force="mesh", process=False)
            except Exception as error:
                raise ValueError(f"{path} is not a readable mesh ({', '.join(MESH_SUFFIXES)}): {error}") from error
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise ValueError(f"{path} holds no triangles; expected a mesh file ({', '.join(MESH_SUFFIXES)}).")
            if not np.all(np.isfinite(mesh.vertices)):
                raise ValueError(f"{path} has vertices with NaN or infinite coordinates.")
            mesh.process()
            mesh.apply_scale(units)
            size = float(np.max(mesh.extents))
            if size > MAX_OBJECT_SIZE:
                raise ValueError(
                    f"{path} is {size:.3g} m across with units={units} m per mesh unit; the tactile tasks expect "
                    f"objects below {MAX_OBJECT_SIZE} m (a few cm). Check units= (1e-3 for millimetres)."
                )
            meshes.append(mesh)
            labels.append(label)
    if not meshes:
        raise FileNotFoundError(
            f"{folder} holds no meshes; expected {folder}/<class>/<name>.stl (or {', '.join(MESH_SUFFIXES)})."
        )
    return meshes, np.array(labels, dtype=np.int64), class_names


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
