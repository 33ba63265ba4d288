"""Reading and validating a user's RGB-D frame for ``pipspose predict`` and
:meth:`pipspose.pose.estimator.PoseEstimator.predict`.

Everything is checked before any network runs, and every failure is one
:class:`~pipspose.errors.InputError` / :class:`~pipspose.errors.DataFormatError` line
that names the file (or array), the field or value, what was expected and how to fix it.

Units and conventions (those of :mod:`pipspose.geometry.camera`):

* RGB: ``(H, W, 3)`` uint8 (an alpha channel is dropped, grey is repeated to 3 channels,
  16-bit or float images are refused).
* Depth: z in metres inside the library. Stored images are read as ``uint16`` =
  millimetres (PNG, TIFF, ``.npy``), ``float`` = metres (32-bit TIFF, ``.npy``), or
  ``value * depth_scale`` metres when ``depth_scale`` (metres per stored unit, the
  RealSense convention: 0.001 for millimetres) is given. 0, NaN and inf = no depth.
  A median valid depth outside :attr:`InputLimits.depth_range_m` means the unit is
  wrong, and is refused with the likely cause.
* Mask: non-zero = object, or ``== instance`` for an id mask.
* Intrinsics: ``K (3, 3)`` in pixels, OpenCV frame; JSON ``{"fx", "fy", "cx", "cy"}``
  or ``{"K": 3x3}`` (see :func:`pipspose.geometry.camera.intrinsics_from_json`).

Every reader takes ``cli``: a hint names the option the caller used, the
``pipspose predict`` flag (``--depth-encoding``) when ``True``, the keyword argument of
:func:`load_frame` and ``PoseEstimator.predict`` (``depth_encoding=``) by default
(:func:`spell_option`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from pipspose.data.nocs_io import CAMERA_NO_DEPTH
from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.geometry.camera import intrinsics_from_json

__all__ = [
    "DEPTH_ENCODINGS",
    "check_point_batch",
    "Frame",
    "InputLimits",
    "check_intrinsics_plausible",
    "check_valid_points",
    "depth_to_metres_checked",
    "load_frame",
    "read_camera",
    "read_depth",
    "read_mask",
    "read_rgb",
    "spell_option",
]

PathLike = str | Path
_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
#: ``raw``: the stored values are the depth; ``nocs_camera``: CAMERA25 packing.
DEPTH_ENCODINGS = ("raw", "nocs_camera")


@dataclass(frozen=True)
class InputLimits:
    """Plausibility bounds of :func:`load_frame`'s checks."""

    depth_range_m: tuple[float, float] = (0.05, 20.0)
    """Median valid depth (metres) of a plausible frame: below 5 cm is a unit error
    (metres stored as integers), above 20 m too (millimetres stored as floats, or
    0.1 mm units read as millimetres)."""
    max_fx_fy_ratio: float = 1.2
    """``max(fx, fy) / min(fx, fy)``; real cameras have square pixels (ratio ~1)."""
    fov_range_deg: tuple[float, float] = (10.0, 170.0)
    """Field of view on each axis implied by ``fx, fy`` and the image size."""


@dataclass
class Frame:
    """One validated RGB-D frame.

    Attributes:
        rgb: ``(H, W, 3)`` uint8, or ``None`` when no colour image was given.
        depth_m: ``(H, W)`` float32 metres, 0 = no depth.
        mask: ``(H, W)`` bool object pixels.
        K: ``(3, 3)`` float64 intrinsics.
        name: the frame's name (file stem) used for output files.
        sources: where each of ``rgb``, ``depth``, ``mask``, ``camera`` came from.
        depth_units: how the stored depth was converted (for the JSON record).
    """

    rgb: np.ndarray | None
    depth_m: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    name: str = "frame"
    sources: dict[str, str] = field(default_factory=dict)
    depth_units: str = ""

    @property
    def num_valid(self) -> int:
        """Mask pixels with valid (positive, finite) depth."""
        return int((self.mask & (self.depth_m > 0)).sum())


#: Keyword arguments named differently from their ``pipspose predict`` flag.
_KEYWORDS = {"camera": "K"}


def spell_option(name: str, cli: bool, value: object = None) -> str:
    """How the caller spells the input ``name``: the ``pipspose predict`` flag
    (``cli=True``) or the keyword argument of :func:`load_frame` and
    ``PoseEstimator.predict``, followed by ``value`` when given (a ``str`` value is
    quoted in Python unless it is an upper-case placeholder such as ``ID``).

    >>> spell_option("depth_encoding", True, "nocs_camera")
    '--depth-encoding nocs_camera'
    >>> spell_option("depth_encoding", False, "nocs_camera")
    "depth_encoding='nocs_camera'"
    >>> spell_option("camera", True), spell_option("camera", False), spell_option("instance", False, "ID")
    ('--camera', 'K=', 'instance=ID')
    """
    if cli:
        flag = "--" + name.replace("_", "-")
        return flag if value is None else f"{flag} {value}"
    key = _KEYWORDS.get(name, name) + "="
    if value is None:
        return key
    placeholder = isinstance(value, str) and value.isupper()
    return key + (str(value) if placeholder or not isinstance(value, str) else repr(value))


# ----------------------------------------------------------------------------- files


def _open_image(path: Path, what: str, option: str, cli: bool) -> Image.Image:
    if not path.is_file():
        hint = "it is a directory" if path.is_dir() else "no such file"
        flag = spell_option(option, cli)
        raise DataFormatError(path, f"{what} not found ({hint}); check the {flag} path")
    try:
        im = Image.open(path)
        im.load()
    except (OSError, SyntaxError, ValueError) as err:
        raise DataFormatError(
            path,
            f"cannot decode the {what} image ({err}); expected one of "
            f"{', '.join(_IMAGE_EXT)} (re-save it, the file may be truncated)",
        ) from err
    return im


def read_rgb(path: PathLike, cli: bool = False) -> np.ndarray:
    """Read a colour image as ``(H, W, 3)`` uint8 (alpha dropped, grey expanded).

    Raises:
        DataFormatError: missing, undecodable, or not 8 bits per channel.
    """
    path = Path(path)
    im = _open_image(path, "RGB", "rgb", cli)
    if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        raise DataFormatError(
            path,
            f"RGB image has {im.mode} pixels (16-bit or float), expected 8-bit RGB; "
            "is this the depth image? Save the colour image as 8-bit PNG/JPEG",
        )
    if im.mode not in ("RGB", "RGBA"):  # palette, grey, grey + alpha, CMYK, YCbCr
        im = im.convert("RGB")
    return as_rgb(np.asarray(im), str(path))


def as_rgb(rgb: Any, source: str = "rgb") -> np.ndarray:
    """``(H, W, 3)`` uint8 view of an ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)`` uint8 array.

    >>> as_rgb(np.zeros((2, 3, 4), np.uint8)).shape
    (2, 3, 3)
    """
    a = np.asarray(rgb)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise InputError(f"{source}: RGB must have shape (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.dtype != np.uint8:
        hint = " (16-bit: divide by 257)" if a.dtype == np.uint16 else " (scale to 0..255)"
        raise InputError(f"{source}: RGB must be uint8, got {a.dtype}; convert it{hint}")
    return np.ascontiguousarray(a[..., :3])


def read_depth(path: PathLike, encoding: str = "raw", cli: bool = False) -> np.ndarray:
    """The stored depth values of a single-channel image or ``.npy`` file, ``(H, W)``,
    unconverted (uint16, int64 for 32-bit PNGs, float32; any numeric dtype from .npy).

    ``encoding="nocs_camera"`` reads the NOCS CAMERA25 packing instead (3-channel PNG,
    ``mm = 256 G + R``, 32001 = no depth; the synthetic benchmark's ``_depth.png``).
    """
    path = Path(path)
    if encoding not in DEPTH_ENCODINGS:
        raise InputError(f"depth encoding must be one of {DEPTH_ENCODINGS}, got {encoding!r}")
    if encoding == "nocs_camera":
        return _read_nocs_camera_depth(path, cli)
    if path.suffix.lower() == ".exr":
        raise DataFormatError(
            path, "OpenEXR depth is not supported; save it as a float32 TIFF or a .npy (metres)"
        )
    if path.suffix.lower() == ".npy":
        if not path.is_file():
            raise DataFormatError(
                path, f"depth not found (no such file); check the {spell_option('depth', cli)} path"
            )
        try:
            a = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise DataFormatError(path, f"cannot read the .npy depth ({err})") from err
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        return a
    im = _open_image(path, "depth", "depth", cli)
    if im.mode in ("I;16", "I;16B", "I;16L"):
        return np.asarray(im).astype(np.uint16)
    if im.mode == "I":  # PIL reads many 16-bit PNGs as 32-bit integers.
        return np.asarray(im).astype(np.int64)
    if im.mode == "F":
        return np.asarray(im).astype(np.float32)
    if im.mode in ("L", "P", "1"):
        raise DataFormatError(
            path,
            f"depth is an 8-bit image (mode {im.mode}), which cannot hold millimetres; "
            "save the raw depth as a 16-bit PNG (mm) or a float32 TIFF/.npy (metres), "
            "not a visualisation",
        )
    raise DataFormatError(
        path,
        f"depth has {len(im.getbands())} channels (mode {im.mode}); expected one channel "
        "(a colourised depth map is not depth: save a 16-bit PNG in mm; NOCS CAMERA-style "
        f"packed depth, 256 G + R: pass {spell_option('depth_encoding', cli, 'nocs_camera')})",
    )


def _read_nocs_camera_depth(path: Path, cli: bool) -> np.ndarray:

    im = _open_image(path, "depth", "depth", cli)
    if im.mode not in ("RGB", "RGBA"):
        raise DataFormatError(
            path,
            f"{spell_option('depth_encoding', cli, 'nocs_camera')} expects a 3-channel 8-bit "
            f"PNG, got mode {im.mode} (a single-channel depth needs the default "
            f"{spell_option('depth_encoding', cli, 'raw')})",
        )
    a = np.asarray(im).astype(np.int64)
    mm = 256 * a[..., 1] + a[..., 0]  # green = high byte, red = low byte, blue unused
    mm[mm == CAMERA_NO_DEPTH] = 0
    return mm.astype(np.uint16)


def depth_to_metres_checked(
    depth: Any,
    depth_scale: float | None = None,
    source: str = "depth",
    limits: InputLimits = InputLimits(),
    cli: bool = False,
) -> tuple[np.ndarray, str]:
    """Convert stored depth ``(H, W)`` to float32 metres and refuse implausible units.

    Integer images are millimetres, float images metres, unless ``depth_scale``
    (metres per stored unit) is given. Returns the metres and a description of the
    conversion.

    >>> m, how = depth_to_metres_checked(np.array([[0, 1500]], np.uint16))
    >>> m.tolist(), how
    ([[0.0, 1.5]], 'uint16 millimetres')
    """
    scale_opt = spell_option("depth_scale", cli)
    a = np.asarray(depth)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise InputError(
            f"{source}: depth must have shape (H, W), got {a.shape} "
            "(one channel; pass the raw sensor depth, not a colourised view)"
        )
    if a.dtype == np.bool_ or a.dtype.kind not in "uif":
        raise InputError(f"{source}: depth must be integer (mm) or float (metres), got {a.dtype}")
    if a.dtype == np.uint8 and depth_scale is None:
        raise InputError(
            f"{source}: depth is uint8, which cannot hold millimetres; give uint16 mm, "
            f"float metres, or {scale_opt} (metres per unit)"
        )
    if depth_scale is not None:
        scale = float(depth_scale)
        if not (math.isfinite(scale) and scale > 0):
            raise InputError(
                f"{source}: {scale_opt} must be a positive number of metres per stored "
                f"unit (0.001 for millimetres), got {depth_scale}"
            )
        how = f"{a.dtype} x {scale:g} m"
    else:
        scale = 1e-3 if a.dtype.kind in "ui" else 1.0
        how = f"{a.dtype} millimetres" if a.dtype.kind in "ui" else f"{a.dtype} metres"
    raw = a.astype(np.float64)
    raw[~np.isfinite(raw)] = 0.0
    if (raw < 0).any():
        raise InputError(
            f"{source}: depth has {int((raw < 0).sum())} negative values (min {raw.min():.4g}); "
            "depth is a distance along the optical axis (use 0 for missing)"
        )
    metres = raw * scale
    valid = metres[metres > 0]
    if valid.size == 0:
        raise InputError(f"{source}: depth has no valid pixel (all zero or non-finite)")
    med = float(np.median(valid))
    lo, hi = limits.depth_range_m
    if not lo <= med <= hi:
        stored = float(np.median(raw[raw > 0]))
        if depth_scale is not None:
            hint = f"check {scale_opt} (metres per stored unit, e.g. 0.001 for millimetres)"
        elif a.dtype.kind in "ui" and med < lo:
            hint = (
                "integer depth is read as millimetres, so these look like metres or "
                f"centimetres stored as integers; store millimetres or pass {scale_opt} "
                "(metres per unit, e.g. 0.01 for centimetres)"
            )
        elif a.dtype.kind in "ui":
            hint = (
                "integer depth is read as millimetres; sensors with finer units (e.g. "
                f"0.1 mm) need {scale_opt} (metres per unit, e.g. 0.0001)"
            )
        elif med > hi:
            hint = (
                "float depth is read as metres; these look like millimetres: pass "
                + spell_option("depth_scale", cli, 0.001)
            )
        else:
            hint = f"float depth is read as metres; if it is normalised, pass {scale_opt}"
        raise InputError(
            f"{source}: median valid depth is {med:.4g} m (stored value {stored:.4g}, read "
            f"as {how}), outside the plausible {lo:g}..{hi:g} m; {hint}"
        )
    return metres.astype(np.float32), how


def read_mask(path: PathLike, cli: bool = False) -> np.ndarray:
    """The stored values of a mask image, ``(H, W)`` integer (colour masks must have
    equal channels, e.g. the NOCS layout's id repeated in R, G, B)."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        if not path.is_file():
            raise DataFormatError(
                path, f"mask not found (no such file); check the {spell_option('mask', cli)} path"
            )
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise DataFormatError(path, f"cannot read the .npy mask ({err})") from err
    im = _open_image(path, "mask", "mask", cli)
    if im.mode in ("RGB", "RGBA", "LA"):
        a = np.asarray(im)
        bands = a[..., :3] if im.mode != "LA" else a[..., :1]
        if not (bands == bands[..., :1]).all():
            raise DataFormatError(
                path,
                "mask is a colour image whose channels differ; save a single-channel mask "
                "(0 = background, non-zero = object) or an id mask with "
                + spell_option("instance", cli, "ID"),
            )
        return bands[..., 0].astype(np.int64)
    if im.mode == "F":
        raise DataFormatError(path, "mask is a float image; save it as an 8- or 16-bit mask")
    return np.asarray(im).astype(np.int64)  # 1, L, P (palette index = id), I;16, I


def mask_from_values(
    values: Any, instance: int | None, source: str = "mask", cli: bool = False
) -> np.ndarray:
    """``(H, W)`` bool object mask: ``values != 0``, or ``values == instance``.

    >>> mask_from_values(np.array([[0, 3], [3, 5]]), 3).tolist()
    [[False, True], [True, False]]
    """
    inst_opt = spell_option("instance", cli, "ID")
    v = np.asarray(values)
    if v.ndim == 3 and v.shape[2] == 1:
        v = v[..., 0]
    if v.ndim != 2:
        raise InputError(f"{source}: mask must have shape (H, W), got {v.shape}")
    if instance is None:
        m = v.astype(bool) if v.dtype != np.bool_ else v
        if not m.any():
            raise InputError(
                f"{source}: mask is empty (no non-zero pixel); the object's pixels must be "
                f"non-zero (or pass {inst_opt} for an id mask)"
            )
        if m.all():
            ids = np.unique(v)[:10].tolist()
            raise InputError(
                f"{source}: mask selects every pixel (values {ids}); is the background "
                f"non-zero (e.g. 255 in NOCS masks)? Pass {inst_opt} to select one id"
            )
        return m
    if v.dtype == np.bool_ or v.dtype.kind not in "ui":
        raise InputError(
            f"{source}: {spell_option('instance', cli)} needs an integer id mask, got dtype {v.dtype}"
        )
    m = v == int(instance)
    if not m.any():
        ids = np.unique(v).tolist()
        shown = ids[:20] + (["..."] if len(ids) > 20 else [])
        raise InputError(
            f"{source}: no pixel has instance id {instance}; ids present: {shown} "
            f"(pick one of them with {spell_option('instance', cli)})"
        )
    return m


def read_camera(path: PathLike, cli: bool = False) -> np.ndarray:
    """``(3, 3)`` intrinsics from a JSON file ``{"fx", "fy", "cx", "cy"}`` or ``{"K": 3x3}``."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(
            path, f"camera file not found; check the {spell_option('camera', cli)} path"
        )
    try:
        obj = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise DataFormatError(
            path, f'not valid JSON ({err}); expected {{"fx", "fy", "cx", "cy"}} or {{"K": 3x3}}'
        ) from err
    return intrinsics_from_json(obj, str(path))


def check_intrinsics_plausible(
    K: Any, width: int, height: int, source: str = "camera", limits: InputLimits = InputLimits()
) -> np.ndarray:
    """Refuse intrinsics that cannot belong to a ``width x height`` pinhole image.

    >>> check_intrinsics_plausible([[500, 0, 320], [0, 500, 240], [0, 0, 1]], 640, 480)[0, 0]
    np.float64(500.0)
    """
    try:
        Kn = np.array(K, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{source}: K must be a 3x3 array of numbers ({err})") from None
    if Kn.shape != (3, 3) or not np.isfinite(Kn).all():
        raise InputError(f"{source}: K must be 3x3 finite numbers, got {Kn.tolist()}")
    if Kn[1, 0] != 0 or Kn[2, 0] != 0 or Kn[2, 1] != 0 or Kn[2, 2] != 1:
        raise InputError(
            f"{source}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {Kn.tolist()} "
            "(transposed? a 3x4 projection matrix?)"
        )
    fx, fy, cx, cy = Kn[0, 0], Kn[1, 1], Kn[0, 2], Kn[1, 2]
    for name, f in (("fx", fx), ("fy", fy)):
        if not f > 0:
            raise InputError(f"{source}: {name} = {f:g} must be > 0 pixels")
    for name, c, size, dim in (("cx", cx, width, "width"), ("cy", cy, height, "height")):
        if not -0.5 <= c <= size - 0.5:
            raise InputError(
                f"{source}: principal point {name} = {c:g} is outside the image ({dim} "
                f"{size}); are the intrinsics for another resolution? Scale fx, fy, cx, cy "
                "by new/old image width"
            )
    ratio = max(fx, fy) / min(fx, fy)
    if ratio > limits.max_fx_fy_ratio:
        raise InputError(
            f"{source}: fx = {fx:g} and fy = {fy:g} differ by a factor {ratio:.3g} (> "
            f"{limits.max_fx_fy_ratio:g}); real cameras have fx ~ fy: check for swapped "
            "values or intrinsics scaled on one axis only"
        )
    lo, hi = limits.fov_range_deg
    for name, f, c, size in (("fx", fx, cx, width), ("fy", fy, cy, height)):
        fov = math.degrees(math.atan((c + 0.5) / f) + math.atan((size - 0.5 - c) / f))
        if not lo <= fov <= hi:
            raise InputError(
                f"{source}: {name} = {f:g} pixels gives a {fov:.3g} deg field of view on a "
                f"{size}-pixel axis, outside {lo:g}..{hi:g} deg; the focal length must be in "
                "pixels (not mm) and for this image size"
            )
    return Kn


def check_valid_points(frame: Frame, need: int) -> int:
    """Raise unless at least ``need`` mask pixels have valid depth; returns the count."""
    n, area = frame.num_valid, int(frame.mask.sum())
    if n < need:
        where = frame.sources.get("mask", "mask")
        raise DegenerateInputError(
            f"{where}: {n} of the mask's {area} pixels have valid depth, the run needs >= "
            f"{need}; is the depth registered to the colour image, the mask on the object, "
            "the object close enough?"
        )
    return n


# ----------------------------------------------------------------------------- frames


def load_frame(
    rgb: PathLike | np.ndarray | None,
    depth: PathLike | np.ndarray,
    mask: PathLike | np.ndarray,
    K: PathLike | np.ndarray | dict | list,
    depth_scale: float | None = None,
    instance: int | None = None,
    name: str | None = None,
    limits: InputLimits = InputLimits(),
    depth_encoding: str = "raw",
    cli: bool = False,
) -> Frame:
    """Read (paths) or take (arrays) one frame and validate it completely.

    Args:
        rgb: path or ``(H, W, 3|4)`` uint8 array, or ``None``.
        depth: path (PNG/TIFF/.npy) or ``(H, W)`` array, see the module docstring.
        mask: path or ``(H, W)`` bool/integer array.
        K: path to a camera JSON, a JSON-like dict, or a ``(3, 3)`` array.
        depth_scale: metres per stored depth unit (``None``: uint16 mm / float m).
        instance: select ``mask == instance`` instead of ``mask != 0``.
        name: output name; default the depth file's stem, else ``"frame"``.
        depth_encoding: ``"raw"`` or ``"nocs_camera"`` (depth files only, see
            :func:`read_depth`).
        cli: hints name ``pipspose predict``'s flags (``--depth-scale``) instead of
            this function's keyword arguments (``depth_scale=``).
    Returns:
        :class:`Frame`.
    Raises:
        InputError, DataFormatError: the first failed check, one line.
    """
    src = {
        k: (str(v) if isinstance(v, (str, Path)) else f"{k} array")
        for k, v in (("rgb", rgb), ("depth", depth), ("mask", mask), ("camera", K))
    }
    img = None
    if rgb is not None:
        img = read_rgb(rgb, cli) if isinstance(rgb, (str, Path)) else as_rgb(rgb, src["rgb"])
    if isinstance(depth, (str, Path)):
        raw = read_depth(depth, depth_encoding, cli)
    else:
        raw = np.asarray(depth)
    values = read_mask(mask, cli) if isinstance(mask, (str, Path)) else np.asarray(mask)
    Kn: Any  # checked by check_intrinsics_plausible below
    if isinstance(K, (str, Path)):
        Kn = read_camera(K, cli)
    elif isinstance(K, dict):
        Kn = intrinsics_from_json(K, src["camera"])
    else:
        Kn = K
    shapes = {"depth": raw.shape[:2], "mask": values.shape[:2]}
    if img is not None:
        shapes = {"rgb": img.shape[:2], **shapes}
    if len(set(shapes.values())) > 1:
        desc = ", ".join(f"{k} {src[k]} is {w}x{h}" for k, (h, w) in shapes.items())
        raise InputError(
            f"image sizes differ (W x H): {desc}; all must be the same resolution "
            "(register and resize the depth and mask to the colour image)"
        )
    depth_m, how = depth_to_metres_checked(raw, depth_scale, src["depth"], limits, cli)
    sel = mask_from_values(values, instance, src["mask"], cli)
    H, W = depth_m.shape
    Kn = check_intrinsics_plausible(Kn, W, H, src["camera"], limits)
    if name is None:
        name = Path(depth).stem if isinstance(depth, (str, Path)) else "frame"
    return Frame(img, depth_m, sel, Kn, name, src, how)


def check_point_batch(points: object, min_points: int) -> torch.Tensor:
    """``points`` as the estimator takes them, ``(B, N, 3)`` finite floats with
    ``N >= min_points``, or an :class:`InputError` / :class:`DegenerateInputError`
    saying what is wrong."""
    if not isinstance(points, torch.Tensor):
        raise InputError(f"points must be a torch.Tensor (B, N, 3), got {type(points).__name__}")
    if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] < 1:
        raise InputError(f"points must have shape (B, N, 3) with B >= 1, got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise InputError(f"points must be floating point, got dtype {points.dtype}")
    bad = ~torch.isfinite(points).all(-1)
    if bool(bad.any()):
        b = int(torch.nonzero(bad)[0, 0])
        raise InputError(
            f"points contains {int(bad.sum())} point(s) with NaN or inf (first in batch "
            f"item {b}); drop invalid depth before estimating"
        )
    if points.shape[1] < min_points:
        raise DegenerateInputError(
            f"points has N={points.shape[1]} points per object; the estimator needs at "
            f"least {min_points}"
        )
    return points
