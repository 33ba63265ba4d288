import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipspose.errors import DataFormatError, DegenerateInputError, InputError
from pipspose.geometry.camera import (
    backproject,
    check_intrinsics,
    depth_to_metres,
    depth_to_points,
    intrinsics_from_json,
    project,
)

F64 = torch.float64
K_CAMERA = [[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]]  # NOCS CAMERA25


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    f=st.floats(100.0, 1000.0),
    aspect=st.floats(0.8, 1.25),
    skew=st.sampled_from([0.0, 1.5]),
)
def test_backproject_then_project_returns_pixels(seed, f, aspect, skew):
    g = torch.Generator().manual_seed(seed)
    H, W = 24, 32
    K = torch.tensor(
        [[f, skew, W / 2 - 0.3], [0.0, f * aspect, H / 2 + 0.2], [0.0, 0.0, 1.0]], dtype=F64
    )
    depth = torch.rand(H, W, generator=g, dtype=F64) * 3 + 0.2
    depth[torch.rand(H, W, generator=g) < 0.2] = 0  # holes
    mask = torch.rand(H, W, generator=g) < 0.6
    bp = backproject(depth, mask, K)
    assert bp.pixels.dtype == torch.long
    valid = mask & (depth > 0)
    assert bp.points.shape == (int(valid.sum()), 3)
    assert torch.allclose(project(bp.points, K), bp.pixels.to(F64), atol=1e-9)
    u, v = bp.pixels.unbind(-1)
    assert torch.equal(bp.points[:, 2], depth[v, u])  # z is the depth value itself
    assert bool(valid[v, u].all())


def test_depth_to_points_centre_and_corner():
    K = torch.tensor([[100.0, 0.0, 1.0], [0.0, 50.0, 2.0], [0.0, 0.0, 1.0]], dtype=F64)
    pts = depth_to_points(torch.full((4, 3), 2.0, dtype=F64), K)
    assert pts.shape == (4, 3, 3)
    # pixel (u, v) = (1, 2) is the principal point; (u, v) = (0, 0) is 1 px left, 2 up.
    assert torch.equal(pts[2, 1], torch.tensor([0.0, 0.0, 2.0], dtype=F64))
    assert torch.allclose(pts[0, 0], torch.tensor([-2.0 / 100, -4.0 / 50, 2.0], dtype=F64))


def test_project_batched_intrinsics_and_gradient():
    pts = torch.tensor([[[0.1, -0.2, 2.0]], [[0.0, 0.0, 1.0]]], dtype=F64, requires_grad=True)
    K = torch.tensor(K_CAMERA, dtype=F64).expand(2, 3, 3).clone()
    K[1, 0, 0] = 300.0
    uv = project(pts, K)
    assert uv.shape == (2, 1, 2)
    assert torch.allclose(
        uv[0, 0], torch.tensor([319.5 + 577.5 * 0.05, 239.5 - 577.5 * 0.1], dtype=F64)
    )
    assert torch.allclose(uv[1, 0], torch.tensor([319.5, 239.5], dtype=F64))
    assert torch.autograd.gradcheck(lambda p: project(p, K), (pts,))


def test_camera_tensor_errors():
    K = torch.tensor(K_CAMERA, dtype=F64)
    with pytest.raises(DegenerateInputError, match=r"1 of 2 have z <= 0"):
        project(torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], dtype=F64), K)
    with pytest.raises(InputError, match=r"points must be a torch.Tensor of shape \(\*, N, 3\)"):
        project(torch.zeros(4, 2), K)
    with pytest.raises(InputError, match=r"K must have shape \(3, 3\) or \(\*, 3, 3\)"):
        project(torch.ones(1, 3), K[:2])
    depth = torch.ones(4, 5, dtype=F64)
    with pytest.raises(InputError, match="mask must be a bool tensor"):
        backproject(depth, torch.ones(4, 5), K)
    with pytest.raises(InputError, match=r"mask shape \(5, 4\) must equal depth_m shape \(4, 5\)"):
        backproject(depth, torch.ones(5, 4, dtype=torch.bool), K)
    with pytest.raises(InputError, match="depth_m must be a torch.Tensor.*torch.from_numpy"):
        backproject(np.ones((4, 5)), torch.ones(4, 5, dtype=torch.bool), K)
    with pytest.raises(InputError, match=r"depth_m must have shape \(H, W\)"):
        depth_to_points(torch.ones(4, 5, 1), K)
    with pytest.raises(InputError, match="depth_m must be floating point"):
        depth_to_points(torch.ones(4, 5, dtype=torch.int32), K)


# ---------------------------------------------------------------- depth units


def test_depth_to_metres_conversions():
    mm = np.array([[0, 1000, 1500], [2000, 0, 750]], dtype=np.uint16)
    m = depth_to_metres(mm)
    assert m.dtype == np.float32
    np.testing.assert_array_equal(m, np.array([[0, 1.0, 1.5], [2.0, 0, 0.75]], dtype=np.float32))
    # BOP: mm = value * depth_scale (e.g. 0.1 for 0.1 mm steps).
    np.testing.assert_allclose(depth_to_metres(mm, depth_scale=0.1), m / 10, rtol=1e-6)
    f = np.array([[0.5, np.nan], [np.inf, 1.25]], dtype=np.float32)
    np.testing.assert_array_equal(depth_to_metres(f), np.array([[0.5, 0], [0, 1.25]], np.float32))
    # A float image in millimetres is accepted once the scale says so.
    np.testing.assert_allclose(depth_to_metres(mm.astype(np.float64), depth_scale=1e-3), m)


def test_depth_to_metres_refuses_wrong_units():
    float_mm = np.full((4, 4), 1200.0, dtype=np.float32)
    with pytest.raises(
        InputError, match=r"^scene/0001\.png: median valid depth is 1200 m.*depth_scale=0\.001"
    ):
        depth_to_metres(float_mm, source="scene/0001.png")
    metres_as_int = np.array([[1, 2], [2, 0]], dtype=np.uint16)
    with pytest.raises(
        InputError, match=r"^cam0: median valid depth is 2 mm.*metres cast.*depth_scale="
    ):
        depth_to_metres(metres_as_int, source="cam0")
    # The same image with the right scale passes.
    np.testing.assert_allclose(depth_to_metres(metres_as_int, depth_scale=1000.0)[0, 1], 2.0)


def test_depth_to_metres_other_errors():
    with pytest.raises(InputError, match=r"d\.png: depth dtype must be uint16.*got uint8"):
        depth_to_metres(np.ones((2, 2), dtype=np.uint8), source="d.png")
    with pytest.raises(InputError, match="got int32"):
        depth_to_metres(np.ones((2, 2), dtype=np.int32))
    with pytest.raises(InputError, match="no valid pixel"):
        depth_to_metres(np.zeros((3, 3), dtype=np.uint16))
    with pytest.raises(InputError, match=r"negative values \(min -1"):
        depth_to_metres(np.array([[1.0, -1.0]]))
    with pytest.raises(InputError, match="depth_scale must be a positive number, got 0"):
        depth_to_metres(np.ones((2, 2), dtype=np.uint16), depth_scale=0)
    with pytest.raises(InputError, match=r"must have shape \(H, W\), got \(2, 2, 3\)"):
        depth_to_metres(np.ones((2, 2, 3), dtype=np.uint16))
    with pytest.raises(InputError, match="must be a numpy array, got Tensor"):
        depth_to_metres(torch.ones(2, 2))


# ---------------------------------------------------------------- intrinsics


def test_check_intrinsics_accepts_real_cameras():
    K = check_intrinsics(K_CAMERA, 640, 480)
    assert K.dtype == np.float64 and K.shape == (3, 3)
    real = [[591.0125, 0, 322.525], [0, 590.16775, 244.11084], [0, 0, 1]]  # REAL275
    check_intrinsics(torch.tensor(real), 640, 480)
    skewed = [[500.0, 2.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
    check_intrinsics(np.array(skewed), 640, 480)
    # field of view with fx = 577.5, W = 640: 2 atan(320 / 577.5) = 58.0 deg (inside)
    assert math.degrees(2 * math.atan(320 / 577.5)) == pytest.approx(58.0, abs=0.05)


@pytest.mark.parametrize(
    "edit, pattern",
    [
        ({(0, 0): 0.0}, r"cam: fx must be > 0 pixels, got 0"),
        ({(1, 1): -5.0}, r"cam: fy must be > 0 pixels, got -5"),
        ({(0, 2): 700.0}, r"principal point cx=700 is outside the image \[-0.5, 639.5\]"),
        ({(1, 2): -3.0}, r"principal point cy=-3 is outside the image \[-0.5, 479.5\]"),
        ({(0, 0): 5000.0}, r"horizontal field of view 7.32 deg from fx=5000 and width 640"),
        ({(1, 1): 10.0}, r"vertical field of view 175 deg from fy=10 and height 480"),
        ({(2, 2): 2.0}, r"last row \(0, 0, 1\)"),
        ({(1, 0): 1.0}, r"upper triangular"),
        ({(0, 1): float("nan")}, r"NaN or inf"),
    ],
)
def test_check_intrinsics_errors_name_field_and_value(edit, pattern):
    K = np.array(K_CAMERA)
    for idx, val in edit.items():
        K[idx] = val
    with pytest.raises(InputError, match=pattern):
        check_intrinsics(K, 640, 480, source="cam")


def test_check_intrinsics_shape_and_size_errors():
    with pytest.raises(InputError, match=r"K must have shape \(3, 3\), got \(2, 3\)"):
        check_intrinsics(np.eye(3)[:2], 640, 480)
    with pytest.raises(InputError, match="image width must be a positive integer, got 0"):
        check_intrinsics(K_CAMERA, 0, 480)
    with pytest.raises(InputError, match="image height must be a positive integer, got 480.0"):
        check_intrinsics(K_CAMERA, 640, 480.0)
    with pytest.raises(InputError, match="K must be a 3x3 array of numbers"):
        check_intrinsics([["a", 0, 0], [0, 1, 0], [0, 0, 1]], 640, 480)


def test_intrinsics_from_json_forms():
    expect = np.array(K_CAMERA)
    np.testing.assert_array_equal(
        intrinsics_from_json({"fx": 577.5, "fy": 577.5, "cx": 319.5, "cy": 239.5}, "a.json"), expect
    )
    np.testing.assert_array_equal(intrinsics_from_json({"K": K_CAMERA}, "a.json"), expect)
    flat = [v for row in K_CAMERA for v in row]
    np.testing.assert_array_equal(
        intrinsics_from_json({"cam_K": flat, "depth_scale": 0.1}, "s"), expect
    )
    obj = {"K": flat, "width": 640, "height": 480}
    np.testing.assert_array_equal(intrinsics_from_json(obj, "a.json"), expect)
    skew = intrinsics_from_json({"fx": 1, "fy": 2, "cx": 3, "cy": 4, "skew": 0.5}, "a.json")
    assert skew[0, 1] == 0.5


def test_intrinsics_from_json_errors_name_file_and_field():
    with pytest.raises(DataFormatError, match=r"^cam\.json: .*missing field\(s\) \['cy'\]"):
        intrinsics_from_json({"fx": 1.0, "fy": 1.0, "cx": 1.0}, "cam.json")
    with pytest.raises(
        DataFormatError, match=r"^cam\.json: field 'fy' must be a finite number, got '5'"
    ):
        intrinsics_from_json({"fx": 1.0, "fy": "5", "cx": 1.0, "cy": 1.0}, "cam.json")
    with pytest.raises(DataFormatError, match=r"field 'fx' must be a finite number, got nan"):
        intrinsics_from_json({"fx": float("nan"), "fy": 1.0, "cx": 1.0, "cy": 1.0}, "cam.json")
    with pytest.raises(DataFormatError, match=r"field 'K' must be 3x3 or 9 finite numbers"):
        intrinsics_from_json({"K": [1, 2, 3, 4]}, "cam.json")
    with pytest.raises(DataFormatError, match=r"field 'cam_K' must be 3x3 or 9 numbers"):
        intrinsics_from_json({"cam_K": [[1, 2], [3]]}, "cam.json")
    with pytest.raises(DataFormatError, match=r"give either 'K' or fx/fy/cx/cy, not both"):
        intrinsics_from_json({"K": K_CAMERA, "fx": 577.5}, "cam.json")
    with pytest.raises(DataFormatError, match=r"^cam\.json: principal point cx=319.5 is outside"):
        intrinsics_from_json({"K": K_CAMERA, "width": 100, "height": 480}, "cam.json")
    with pytest.raises(DataFormatError, match="intrinsics must be a JSON object, got list"):
        intrinsics_from_json([1, 2], "cam.json")
