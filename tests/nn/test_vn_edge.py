import torch

from pipspose.configs import field_preset
from pipspose.geometry.rotations import random_rotations
from pipspose.models.field import ImplicitField
from pipspose.nn.pointops import knn
from pipspose.nn.vn import EPS
from pipspose.nn.vn_edge import VNEdgeConv, VNEdgeEncoder
from pipspose.testing import torch_threads

VN = dict(backbone="vn", channels=(8, 8, 16), neighbors=6, prop_channels=(16,), head_hidden=(32,))


def _rot(B, seed):
    return random_rotations(B, torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_edge_conv_is_equivariant_for_any_rotation():
    torch.manual_seed(0)
    conv = VNEdgeConv(1, 5, cross=True).double()
    p = torch.randn(2, 40, 3, dtype=torch.float64)
    R = _rot(2, 1)
    nbr = knn(p, 6)
    y = conv(p.transpose(1, 2)[:, None], nbr, p)
    pr = p @ R.transpose(1, 2)
    yr = conv(pr.transpose(1, 2)[:, None], knn(pr, 6), pr)
    assert torch.allclose(torch.einsum("bij,bcjn->bcin", R, y), yr, atol=1e-12)


def test_edge_conv_matches_the_per_edge_formula():
    # W_a (f_m - f_n) + W_b f_n per edge, leaky-ReLU, mean over neighbours
    torch.manual_seed(1)
    conv = VNEdgeConv(3, 4).double()
    f = torch.randn(1, 3, 3, 12, dtype=torch.float64)
    nbr = knn(torch.randn(1, 12, 3, dtype=torch.float64), 4)
    got = conv(f, nbr)
    c = 4
    n, m = 5, nbr[0, 5]
    fm, fn = f[0, :, :, m], f[0, :, :, n][..., None]  # (C, 3, K), (C, 3, 1)
    wa, wb = conv.w_nbr, conv.w_ctr
    e = torch.einsum("oc,cdk->odk", wa, fm - fn) + torch.einsum("oc,cdk->odk", wb, fn)
    x, d = e[:c], e[c:]
    dot = (x * d).sum(1, keepdim=True)
    relu = torch.where(dot >= 0, x, x - dot / ((d * d).sum(1, keepdim=True) + EPS) * d)
    want = (0.2 * x + 0.8 * relu).mean(-1)
    assert torch.allclose(got[0, :, :, n], want, atol=1e-10)


def test_encoder_gradients_reach_every_weight():
    enc = VNEdgeEncoder((6, 6), 8, 5)
    out = enc(torch.randn(2, 30, 3))
    (out.point_features.square().mean() + out.global_features.square().mean()).backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, name


def test_vn_field_is_invariant_to_any_rotation_and_translation():
    with torch_threads(1):
        torch.manual_seed(2)
        net = ImplicitField(field_preset("tiny", **VN, input_scale=0.5)).double().eval()
        p = torch.randn(3, 64, 3, dtype=torch.float64) * 0.3
        q = torch.randn(3, 20, 3, dtype=torch.float64) * 0.5
        R, t = _rot(3, 3), torch.randn(3, 1, 3, dtype=torch.float64)
        a = net(p, q)
        b = net(p @ R.transpose(1, 2) + t, q @ R.transpose(1, 2) + t)
        assert torch.allclose(a.coords, b.coords, atol=1e-10)
        assert torch.allclose(a.cov, b.cov, atol=1e-10)


def test_fixed_input_scale_keeps_the_scale_of_an_occluded_cloud():
    # with input_scale the field sees the kept half at its true size: the normalised
    # points of the half are the same points as in the whole (up to the centre shift)
    from pipspose.models.field import normalize_input

    p = torch.randn(1, 100, 3, dtype=torch.float64)
    half = p[:, p[0, :, 0] > 0]
    full, part = normalize_input(p, p, 0.5), normalize_input(half, half, 0.5)
    assert float(full.radius) == float(part.radius) == 0.5
    rms_full, rms_part = normalize_input(p, p), normalize_input(half, half)
    assert float(rms_part.radius) < 0.9 * float(rms_full.radius)
