import pytest
import torch

from pipspose.configs import field_preset
from pipspose.errors import DegenerateInputError, InputError
from pipspose.geometry.rotations import random_rotations, rotation_group
from pipspose.models.field import ImplicitField, normalize_input, vn_neighborhood_max_pool
from pipspose.models.heads import anisotropic_covariance
from pipspose.testing import torch_threads
from pipspose.testing.equivariance import equivariance_report

# Small enough for fp64 checks over a whole group; K = 6, r = 4 needs N >= 97.
SMALL = dict(
    num_points=120,
    channels=(8, 8, 12, 12, 16),
    neighbors=6,
    num_support=3,
    group="T",
    prop_channels=(16,),
    head_hidden=(32,),
)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # These models are small: on a shared 2-core box, intra-op threads only spin and
    # wait (measured 20x slower with 2 threads under load), so run them on one.
    with torch_threads(1):
        yield


def _net(dtype=torch.float64, **kw) -> ImplicitField:
    cfg = field_preset("tiny", **{**SMALL, **kw})
    return ImplicitField(cfg).to(dtype)


def _eval_net(dtype=torch.float64, **kw) -> ImplicitField:
    # A few training-mode passes give non-trivial batch-norm running statistics; eval
    # mode (inference) is where exactness is promised, see the train-mode test below.
    net = _net(dtype, **kw)
    p, q = _inputs(dtype=dtype)
    rgb = torch.randn(2, 120, kw["rgb_dim"], dtype=dtype) if kw.get("rgb_dim") else None
    with torch.no_grad():
        for _ in range(3):
            net(p, q, rgb)
    return net.eval()


def _inputs(B=2, N=120, Q=30, dtype=torch.float64):
    g = torch.Generator().manual_seed(7)
    # An anisotropic blob away from the origin, like a camera-frame object.
    p = torch.randn(B, N, 3, generator=g, dtype=dtype) * torch.tensor(
        [0.08, 0.05, 0.03], dtype=dtype
    )
    p = p + torch.tensor([0.1, -0.05, 0.7], dtype=dtype)
    q = p[:, :Q] + 0.03 * torch.randn(B, Q, 3, generator=g, dtype=dtype)
    return p, q


def _outputs(net, rgb=None):
    def f(points, queries):
        out = net(points, queries, rgb)
        return tuple(o for o in out if o is not None)

    return f


def _invariance(net, rotations, dtype, rgb=None):
    p, q = _inputs(dtype=dtype)
    n_out = len(_outputs(net, rgb)(p, q))
    rep = equivariance_report(
        _outputs(net, rgb),
        {"points": (p, "points"), "queries": (q, "points")},
        ["scalars"] * n_out,
        rotations=rotations,
        translation=True,
        dtype=dtype,
        generator=torch.Generator().manual_seed(1),
    )
    return rep


@pytest.mark.parametrize("uncertainty", ["anisotropic", "scalar"])
def test_whole_model_equivariance_exact_for_every_group_element_fp64(uncertainty):
    net = _eval_net(uncertainty=uncertainty, sdf=True)
    rep = _invariance(net, rotation_group("T", dtype=torch.float64), torch.float64)
    assert rep.max_abs.shape == (12, 5 if uncertainty == "anisotropic" else 4)
    assert float(rep.max_abs.max()) <= 1e-9


def test_whole_model_equivariance_icosahedral_group_fp64():
    net = _eval_net(group="I", channels=(4, 4, 8, 8, 8), num_support=2)
    rep = _invariance(net, rotation_group("I", dtype=torch.float64), torch.float64)
    assert rep.max_abs.shape[0] == 60
    assert float(rep.max_abs.max()) <= 1e-9


def test_whole_model_equivariance_fp32_eval_mode():
    net = _eval_net(torch.float32)
    rep = _invariance(net, rotation_group("T"), torch.float32)
    assert float(rep.max_abs.max()) <= 1e-4


@pytest.mark.slow
def test_whole_model_equivariance_fp32_cpu_preset_icosahedral_with_float64_cloud():
    # The cpu preset (512 points, U = 7, |G| = 60) in float32: a float32 camera-frame
    # cloud 0.7 m away is rounded at 6e-8 m (1e-6 of the object's radius) and the
    # network amplifies that to ~6e-4 (docs/performance.md); passing the cloud in float64
    # (the field centres it before the cast) keeps the error under the 1e-4 bound. ~90 s.
    cfg = field_preset("medium")
    net = ImplicitField(cfg).eval()
    g = torch.Generator().manual_seed(0)
    p = torch.randn(1, cfg.num_points, 3, generator=g, dtype=torch.float64)
    p = p * torch.tensor([0.05, 0.035, 0.02], dtype=torch.float64)
    p = p + torch.tensor([0.1, -0.05, 0.7], dtype=torch.float64)
    q = p[:, :64] + 0.02 * torch.randn(1, 64, 3, generator=g, dtype=torch.float64)
    rep = equivariance_report(
        lambda points, queries: tuple(net(points, queries)[:2]),
        {"points": (p, "points"), "queries": (q, "points")},
        ["scalars", "scalars"],
        rotations=rotation_group("I", dtype=torch.float64),
        translation=True,
        dtype=torch.float32,
        input_dtype=torch.float64,
        generator=torch.Generator().manual_seed(1),
    )
    assert rep.max_abs.shape == (60, 2)
    assert float(rep.max_abs.max()) <= 1e-4


def test_whole_model_equivariance_in_training_mode_up_to_batch_norm_rounding():
    # Batch statistics are invariant too, but dividing by a small per-channel batch std
    # amplifies rounding (at init ~1e-15 -> ~1e-8 over the layers); still far from O(1).
    net = _net()
    rep = _invariance(net, rotation_group("T", dtype=torch.float64), torch.float64)
    assert float(rep.max_abs.max()) <= 1e-6


def test_random_rotations_are_only_approximately_equivariant():
    # The group conv is exact for G only; with random rotations the error is real
    # (measured in benchmarks/field.py and docs), and far above the group's.
    net = _eval_net()
    exact = _invariance(net, rotation_group("T", dtype=torch.float64), torch.float64)
    rand = _invariance(
        net, random_rotations(4, torch.Generator().manual_seed(2), torch.float64), torch.float64
    )
    assert float(rand.rel_mean[:, 0].mean()) > 1e3 * float(exact.rel_mean[:, 0].max()) + 1e-6
    assert torch.isfinite(rand.rel_mean).all()


def test_gcn3d_backbone_is_translation_invariant_but_not_rotation_invariant():
    net = _eval_net(backbone="gcn3d")
    eye = torch.eye(3, dtype=torch.float64)[None]
    moved = _invariance(net, eye, torch.float64)  # translation only
    assert float(moved.max_abs.max()) <= 1e-9
    rotated = _invariance(net, rotation_group("T", dtype=torch.float64)[1:4], torch.float64)
    assert float(rotated.max_abs.max()) > 1e-3


def test_outputs_are_scale_invariant():
    net = _eval_net(sdf=True)
    p, q = _inputs()
    a, b = net(p, q), net(2.5 * p, 2.5 * q)
    for x, y in zip(a, b):
        if x is not None:
            torch.testing.assert_close(x, y, atol=1e-6, rtol=1e-6)


def test_cov_is_the_canonical_frame_covariance_hence_invariant_not_rotated():
    net = _eval_net()
    p, q = _inputs()
    out = net(p, q)
    g = rotation_group("T", dtype=torch.float64)[5]
    moved = net(p @ g.T, q @ g.T)
    torch.testing.assert_close(moved.cov, out.cov, atol=1e-9, rtol=0)
    rotated_with_camera = g @ out.cov @ g.T
    assert (moved.cov - rotated_with_camera).abs().max() > 1e-6
    # Sigma = R S S^T R^T from the returned factors, symmetric positive definite.
    torch.testing.assert_close(out.cov, anisotropic_covariance(out.scale_raw, out.quat, 1e-3))
    torch.testing.assert_close(out.quat.norm(dim=-1), torch.ones(2, 30, dtype=torch.float64))
    assert float(torch.linalg.eigvalsh(out.cov.detach()).min()) >= 1e-6 * (1 - 1e-6)


@pytest.mark.parametrize("backbone", ["so3", "gcn3d"])
def test_gradients_reach_every_parameter(backbone):
    net = _net(backbone=backbone, sdf=True, rgb_dim=5)
    p, q = _inputs()
    rgb = torch.randn(2, 120, 5, dtype=torch.float64)
    out = net(p, q, rgb)
    loss = out.coords.square().mean() + out.sdf.square().mean()
    loss = loss + torch.logdet(out.cov).mean() + out.cov.diagonal(dim1=-2, dim2=-1).sum(-1).mean()
    loss.backward()
    missing = [
        n for n, prm in net.named_parameters() if prm.grad is None or prm.grad.abs().sum() == 0
    ]
    assert not missing


def test_rgb_features_are_fused_and_keep_the_invariance():
    net = _eval_net(rgb_dim=4)
    p, q = _inputs()
    rgb = torch.randn(2, 120, 4, dtype=torch.float64)
    a, b = net(p, q, rgb).coords, net(p, q, torch.zeros_like(rgb)).coords
    assert (a - b).abs().max() > 1e-6
    rep = _invariance(net, rotation_group("T", dtype=torch.float64)[:6], torch.float64, rgb=rgb)
    assert float(rep.max_abs.max()) <= 1e-9


def test_point_order_does_not_matter_and_queries_are_independent_in_eval():
    net = _eval_net()
    p, q = _inputs()
    perm = torch.randperm(120, generator=torch.Generator().manual_seed(4))
    ref = net(p, q)
    torch.testing.assert_close(net(p[:, perm], q).coords, ref.coords, atol=1e-9, rtol=0)
    torch.testing.assert_close(net(p, q[:, 3:9]).coords, ref.coords[:, 3:9], atol=1e-12, rtol=0)


@pytest.mark.parametrize(
    ("uncertainty", "sdf"), [("anisotropic", False), ("scalar", True), ("none", False)]
)
def test_output_fields_per_variant(uncertainty, sdf):
    net = _net(torch.float32, uncertainty=uncertainty, sdf=sdf)
    p, q = _inputs(dtype=torch.float32)
    out = net(p, q)
    assert out.coords.shape == (2, 30, 3)
    assert (out.sdf is not None) == sdf and (not sdf or out.sdf.shape == (2, 30))
    if uncertainty == "anisotropic":
        assert out.cov.shape == (2, 30, 3, 3) and out.sigma is None
        assert out.scale_raw.shape == (2, 30, 3) and out.quat.shape == (2, 30, 4)
    elif uncertainty == "scalar":
        assert out.sigma.shape == (2, 30) and out.scale_raw is None and out.quat is None
        eye = torch.eye(3).expand(2, 30, 3, 3)
        torch.testing.assert_close(out.cov, out.sigma[..., None, None] ** 2 * eye)
    else:
        assert out.cov is None and out.sigma is None and out.quat is None


def test_normalize_input_centres_and_scales():
    p, q = _inputs()
    n = normalize_input(p, q)
    torch.testing.assert_close(n.points.mean(1), torch.zeros(2, 3, dtype=torch.float64))
    torch.testing.assert_close(
        n.points.square().sum(-1).mean(-1), torch.ones(2, dtype=torch.float64)
    )
    torch.testing.assert_close(n.queries * n.radius + n.center, q)


def test_bad_input_is_reported_clearly():
    net = _net(torch.float32, rgb_dim=0)
    p, q = _inputs(dtype=torch.float32)
    with pytest.raises(DegenerateInputError, match=r"N=50 points.*N >= 97"):
        net(p[:, :50], q)
    with pytest.raises(DegenerateInputError, match=r"K=6"):
        net(p[:, :5], q)
    nan = p.clone()
    nan[1, 7, 2] = float("nan")
    with pytest.raises(InputError, match="points contains 1 point"):
        net(nan, q)
    with pytest.raises(InputError, match=r"queries must have shape \(B, \*, 3\)"):
        net(p, q[..., :2])
    with pytest.raises(InputError, match=r"queries must have shape \(B=2"):
        net(p, q[:1])
    with pytest.raises(InputError, match="dtype"):
        net(p.double(), q)
    with pytest.raises(InputError, match="dtype"):
        net(p.long(), q.long())
    with pytest.raises(InputError, match="rgb_dim=0"):
        net(p, q, torch.zeros(2, 120, 3))
    with pytest.raises(DegenerateInputError, match="zero spread"):
        net(torch.ones(2, 120, 3), q)
    rgb_net = _net(torch.float32, rgb_dim=3)
    with pytest.raises(InputError, match="rgb_feats .* is required"):
        rgb_net(p, q)
    with pytest.raises(InputError, match=r"rgb_feats must have shape \(B=2, N=120, C=3\)"):
        rgb_net(p, q, torch.zeros(2, 120, 4))
    with pytest.raises(InputError, match="FieldConfig"):
        ImplicitField({"backbone": "so3"})


@pytest.mark.slow
def test_paper_preset_forward_backward():
    net = ImplicitField(field_preset("paper"))
    p = torch.randn(1, 1024, 3)
    out = net(p, torch.randn(1, 256, 3))
    out.coords.sum().backward()
    assert out.cov.shape == (1, 256, 3, 3)


def test_vn_neighborhood_max_pool_is_equivariant_and_passes_gradients():
    p = torch.randn(2, 40, 3, dtype=torch.float64)
    f = torch.randn(2, 5, 3, 40, dtype=torch.float64, requires_grad=True)
    kept, pooled = vn_neighborhood_max_pool(p, f, 10, 4)
    assert kept.shape == (2, 10, 3) and pooled.shape == (2, 5, 3, 10)
    R = random_rotations(1, torch.Generator().manual_seed(5), torch.float64)[0]
    kept2, pooled2 = vn_neighborhood_max_pool(p @ R.T, torch.einsum("ij,bcjn->bcin", R, f), 10, 4)
    torch.testing.assert_close(kept2, kept @ R.T)
    torch.testing.assert_close(pooled2, torch.einsum("ij,bcjn->bcin", R, pooled))
    # Each pooled vector is the longest of its neighbourhood's, per channel.
    for i in (0, 7):
        near = (p[1] - kept[1, i]).norm(dim=-1).topk(4, largest=False).indices
        cand = f[1][:, :, near].detach()  # (C, 3, 4)
        best = cand.norm(dim=1).max(-1).indices
        torch.testing.assert_close(pooled[1, :, :, i], cand[torch.arange(5), :, best])
    pooled.sum().backward()
    assert float(f.grad.abs().sum()) > 0


def test_fast_and_naive_conv_give_the_same_field():
    fast = _eval_net()
    naive = ImplicitField(fast.cfg.replace(conv_impl="naive")).double()
    naive.load_state_dict(fast.state_dict())
    naive.eval()
    p, q = _inputs()
    torch.testing.assert_close(naive(p, q).coords, fast(p, q).coords, atol=1e-10, rtol=1e-10)
