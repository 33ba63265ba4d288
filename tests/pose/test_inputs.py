"""Input validation of ``pipspose predict`` / ``PoseEstimator.predict``: every check
refuses a bad frame with a one-line message that names the file and the fix, and the
accepted encodings convert to the right metres, pixels and masks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.pose.inputs import (
    as_rgb,
    check_intrinsics_plausible,
    check_valid_points,
    depth_to_metres_checked,
    load_frame,
    mask_from_values,
    read_camera,
    read_depth,
    read_mask,
    read_rgb,
)

H, W = 48, 64
K_OK = {"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}


def _one_line(err: pytest.ExceptionInfo) -> str:
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def _save(path: Path, array: np.ndarray) -> Path:
    Image.fromarray(array).save(path)
    return path


@pytest.fixture
def frame_files(tmp_path: Path) -> dict[str, Path]:
    """A valid frame: a 20x20 object at 0.8 m in front of a 1.5 m wall."""
    rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 1500, np.uint16)
    mask = np.zeros((H, W), np.uint8)
    depth[10:30, 20:40], mask[10:30, 20:40] = 800, 255
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(K_OK))
    return {
        "rgb": _save(tmp_path / "rgb.png", rgb),
        "depth": _save(tmp_path / "depth.png", depth),
        "mask": _save(tmp_path / "mask.png", mask),
        "K": cam,
    }


def test_valid_frame_converts_units_pixels_and_mask(frame_files: dict[str, Path]) -> None:
    f = load_frame(**frame_files)
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
    assert f.depth_m.dtype == np.float32 and f.depth_m[15, 25] == pytest.approx(0.8)
    assert f.mask.sum() == 400 and f.num_valid == 400
    assert f.K[0, 0] == 60.0 and f.K[1, 2] == 23.5
    assert f.name == "depth" and f.depth_units == "uint16 millimetres"
    assert check_valid_points(f, 400) == 400


# ------------------------------------------------------------------------- rgb


def test_missing_rgb_names_the_option(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError) as e:
        read_rgb(tmp_path / "nope.png")
    assert "nope.png" in _one_line(e) and "check the rgb= path" in str(e.value)
    with pytest.raises(DataFormatError, match="check the --rgb path"):
        read_rgb(tmp_path / "nope.png", cli=True)


def test_undecodable_rgb(tmp_path: Path) -> None:
    (tmp_path / "bad.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(DataFormatError) as e:
        read_rgb(tmp_path / "bad.png")
    assert "cannot decode" in _one_line(e) and "bad.png" in str(e.value)


def test_16bit_rgb_is_refused(tmp_path: Path) -> None:
    p = _save(tmp_path / "d.png", np.full((H, W), 900, np.uint16))
    with pytest.raises(DataFormatError) as e:
        read_rgb(p)
    assert "16-bit" in _one_line(e) and "8-bit" in str(e.value)


def test_rgba_drops_alpha_and_grey_expands(tmp_path: Path) -> None:
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 200, 7
    assert read_rgb(_save(tmp_path / "a.png", rgba)).shape == (H, W, 3)
    assert (read_rgb(tmp_path / "a.png")[..., 0] == 200).all()
    grey = read_rgb(_save(tmp_path / "g.png", np.full((H, W), 9, np.uint8)))
    assert grey.shape == (H, W, 3) and (grey == 9).all()


def test_float_rgb_array_is_refused() -> None:
    with pytest.raises(InputError) as e:
        as_rgb(np.zeros((H, W, 3), np.float32))
    assert "uint8" in _one_line(e) and "float32" in str(e.value)


# ----------------------------------------------------------------------- depth


def test_8bit_depth_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError) as e:
        read_depth(_save(tmp_path / "d8.png", np.full((H, W), 80, np.uint8)))
    assert "8-bit" in _one_line(e) and "16-bit PNG" in str(e.value)


def test_colour_depth_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError) as e:
        read_depth(_save(tmp_path / "dc.png", np.zeros((H, W, 3), np.uint8)))
    assert "3 channels" in _one_line(e) and "depth_encoding='nocs_camera'" in str(e.value)
    with pytest.raises(DataFormatError, match="pass --depth-encoding nocs_camera"):
        read_depth(tmp_path / "dc.png", cli=True)


def test_nocs_camera_depth_encoding(tmp_path: Path) -> None:
    mm = np.full((H, W), 1234, np.int64)
    mm[0, 0] = 32001  # the encoding's "no depth"
    packed = np.stack([mm % 256, mm // 256, np.zeros_like(mm)], -1).astype(np.uint8)
    d = read_depth(_save(tmp_path / "c.png", packed), "nocs_camera")
    assert d.dtype == np.uint16 and d[0, 0] == 0 and (d.ravel()[1:] == 1234).all()
    with pytest.raises(DataFormatError) as e:
        read_depth(_save(tmp_path / "one.png", np.full((H, W), 900, np.uint16)), "nocs_camera")
    assert "expects a 3-channel 8-bit PNG" in _one_line(e)
    with pytest.raises(InputError, match="depth encoding must be one of"):
        read_depth(tmp_path / "c.png", "zip")


def test_exr_depth_is_refused_with_alternatives(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError) as e:
        read_depth(tmp_path / "d.exr")
    assert "OpenEXR" in _one_line(e) and ".npy" in str(e.value)


def test_float_tiff_and_npy_are_metres(tmp_path: Path) -> None:
    d = np.full((H, W), 1.25, np.float32)
    Image.fromarray(d).save(tmp_path / "d.tif")
    np.save(tmp_path / "d.npy", d.astype(np.float64))
    for p in (tmp_path / "d.tif", tmp_path / "d.npy"):
        m, how = depth_to_metres_checked(read_depth(p), source=str(p))
        assert m[0, 0] == pytest.approx(1.25) and "metres" in how


@pytest.mark.parametrize(
    ("values", "dtype", "expect"),
    [
        (2, np.uint16, "metres or centimetres stored as integers"),  # metres as integers
        (30000, np.uint16, "0.0001"),  # 0.1 mm units read as mm
        (800.0, np.float32, "depth_scale=0.001"),  # millimetres in a float image
        (0.004, np.float32, "normalised"),
    ],
)
def test_implausible_depth_units(values: float, dtype: type, expect: str) -> None:
    d = np.full((H, W), values, dtype)
    d[0, 0] = 0
    with pytest.raises(InputError) as e:
        depth_to_metres_checked(d, source="depth.png")
    msg = _one_line(e)
    assert msg.startswith("depth.png: median valid depth") and expect in msg
    assert "--" not in msg  # the Python API names keyword arguments, not CLI flags


def test_depth_scale_converts_and_is_checked() -> None:
    d = np.full((H, W), 8000, np.uint16)  # 0.1 mm units
    m, how = depth_to_metres_checked(d, depth_scale=1e-4)
    assert m[0, 0] == pytest.approx(0.8, abs=1e-6) and "x 0.0001 m" in how
    with pytest.raises(InputError) as e:
        depth_to_metres_checked(d, depth_scale=1.0)  # 8 km
    assert "check depth_scale=" in _one_line(e)
    with pytest.raises(InputError, match="check --depth-scale"):
        depth_to_metres_checked(d, depth_scale=1.0, cli=True)
    with pytest.raises(InputError) as e:
        depth_to_metres_checked(d, depth_scale=-1)
    assert "positive number of metres per stored unit" in _one_line(e)


def test_negative_and_empty_depth() -> None:
    d = np.full((H, W), 1.0, np.float32)
    d[3, 4] = -1
    with pytest.raises(InputError) as e:
        depth_to_metres_checked(d)
    assert "1 negative values" in _one_line(e)
    with pytest.raises(InputError) as e:
        depth_to_metres_checked(np.full((H, W), np.nan, np.float32))
    assert "no valid pixel" in _one_line(e)


def test_nan_depth_is_no_depth() -> None:
    d = np.full((H, W), 1.0, np.float32)
    d[:, :10] = np.nan
    m, _ = depth_to_metres_checked(d)
    assert (m[:, :10] == 0).all() and (m[:, 10:] == 1).all()


# ------------------------------------------------------------------------ mask


def test_empty_mask() -> None:
    with pytest.raises(InputError) as e:
        mask_from_values(np.zeros((H, W), np.uint8), None, "m.png")
    assert "m.png: mask is empty" in _one_line(e)


def test_mask_selecting_everything_suggests_instance() -> None:
    v = np.full((H, W), 255, np.uint8)
    v[:5, :5] = 1
    with pytest.raises(InputError) as e:
        mask_from_values(v, None, "m.png")
    assert "every pixel" in _one_line(e) and "Pass instance=ID" in str(e.value)
    with pytest.raises(InputError, match="Pass --instance ID"):
        mask_from_values(v, None, "m.png", cli=True)
    assert mask_from_values(v, 1).sum() == 25


def test_missing_instance_lists_present_ids() -> None:
    v = np.full((H, W), 255, np.uint8)
    v[:5, :5] = 3
    with pytest.raises(InputError) as e:
        mask_from_values(v, 4, "m.png")
    assert "instance id 4" in _one_line(e) and "[3, 255]" in str(e.value)


def test_colour_mask_must_have_equal_channels(tmp_path: Path) -> None:
    ids = np.zeros((H, W, 3), np.uint8)
    ids[:4, :4] = 7
    assert read_mask(_save(tmp_path / "ok.png", ids))[0, 0] == 7  # the NOCS layout
    ids[0, 0, 1] = 9
    with pytest.raises(DataFormatError) as e:
        read_mask(_save(tmp_path / "bad.png", ids))
    assert "channels differ" in _one_line(e) and "bad.png" in str(e.value)


def test_too_few_valid_points_reports_counts(frame_files: dict[str, Path]) -> None:
    f = load_frame(**frame_files)
    f.depth_m[f.mask] = 0
    f.depth_m[10, 20:30] = 0.8
    with pytest.raises(DegenerateInputError) as e:
        check_valid_points(f, 129)
    msg = _one_line(e)
    assert "10 of the mask's 400 pixels" in msg and ">= 129" in msg and "mask.png" in msg


# ---------------------------------------------------------------------- camera


def test_camera_file_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError) as e:
        read_camera(tmp_path / "none.json")
    assert "check the K= path" in _one_line(e)
    with pytest.raises(DataFormatError, match="check the --camera path"):
        read_camera(tmp_path / "none.json", cli=True)
    (tmp_path / "bad.json").write_text("{fx: 1")
    with pytest.raises(DataFormatError) as e:
        read_camera(tmp_path / "bad.json")
    assert "not valid JSON" in _one_line(e)
    (tmp_path / "part.json").write_text('{"fx": 500, "fy": 500}')
    with pytest.raises(DataFormatError) as e:
        read_camera(tmp_path / "part.json")
    assert "['cx', 'cy']" in _one_line(e)
    (tmp_path / "k.json").write_text(json.dumps({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}))
    assert read_camera(tmp_path / "k.json")[1, 1] == 500


@pytest.mark.parametrize(
    ("K", "expect"),
    [
        ([[0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]], "fx = 0 must be > 0"),
        ([[60, 0, 319.5], [0, 60, 23.5], [0, 0, 1]], "another resolution"),
        ([[60, 0, 31.5], [0, 60, 23.5], [31.5, 23.5, 1]], "transposed"),
        ([[60, 0, 31.5], [0, 90, 23.5], [0, 0, 1]], "differ by a factor 1.5"),
        ([[2, 0, 31.5], [0, 2, 23.5], [0, 0, 1]], "in pixels (not mm)"),
        ([[6000, 0, 31.5], [0, 6000, 23.5], [0, 0, 1]], "field of view"),
    ],
)
def test_implausible_intrinsics(K: list, expect: str) -> None:
    with pytest.raises(InputError) as e:
        check_intrinsics_plausible(K, W, H, "cam.json")
    msg = _one_line(e)
    assert msg.startswith("cam.json:") and expect in msg


# ------------------------------------------------------------------- the frame


def test_size_mismatch_names_every_file(frame_files: dict[str, Path], tmp_path: Path) -> None:
    small = _save(tmp_path / "small.png", np.full((H // 2, W // 2), 1000, np.uint16))
    with pytest.raises(InputError) as e:
        load_frame(frame_files["rgb"], small, frame_files["mask"], frame_files["K"])
    msg = _one_line(e)
    assert f"small.png is {W // 2}x{H // 2}" in msg and f"rgb.png is {W}x{H}" in msg


def test_arrays_and_paths_give_the_same_frame(frame_files: dict[str, Path]) -> None:
    a = load_frame(**frame_files)
    b = load_frame(
        np.asarray(Image.open(frame_files["rgb"])),
        np.asarray(Image.open(frame_files["depth"])).astype(np.uint16),
        np.asarray(Image.open(frame_files["mask"])) > 0,
        K_OK,
    )
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
    assert np.array_equal(a.mask, b.mask) and np.array_equal(a.K, b.K)
    assert b.sources["depth"] == "depth array"
