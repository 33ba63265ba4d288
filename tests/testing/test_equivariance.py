import pytest
import torch

from pipspose.errors import InputError
from pipspose.geometry.rotations import rotation_group
from pipspose.testing.equivariance import (
    assert_equivariant,
    equivariance_error,
    equivariance_report,
)


def _vec(generator, dtype=torch.float64):
    return torch.randn(2, 3, 3, 7, generator=generator, dtype=dtype)


def test_equivariant_functions_pass(generator):
    x = _vec(generator)
    p = torch.randn(2, 9, 3, generator=generator, dtype=torch.float64)
    w = torch.randn(4, 3, generator=generator, dtype=torch.float64)
    # Points + invariant weights in, (vectors, scalars) out.
    f = lambda p, x, w: (
        torch.einsum("oc,bcdn->bodn", w, x),
        (p - p.mean(1, keepdim=True)).norm(dim=-1),
    )
    inputs = {"p": (p, "points"), "x": (x, "vectors"), "w": (w, "scalars")}
    assert_equivariant(
        f, inputs, ("vectors", "scalars"), translation=True, atol=1e-12, generator=generator
    )


def test_catches_non_equivariant_function(generator):
    x = _vec(generator)
    # Adding a fixed vector is not equivariant (it is only on the axis it points along).
    f = lambda x: x + torch.tensor([1.0, 0.0, 0.0], dtype=x.dtype).view(1, 1, 3, 1)
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(f, {"x": (x, "vectors")}, "vectors", generator=generator)
    # A coordinate-wise nonlinearity is not either; nor is reading one coordinate.
    with pytest.raises(AssertionError):
        assert_equivariant(torch.relu, {"input": (x, "vectors")}, "vectors", generator=generator)
    with pytest.raises(AssertionError):
        assert_equivariant(lambda x: x[:, :, 0], {"x": (x, "vectors")}, "scalars")


def test_catches_non_translation_invariance(generator):
    p = torch.randn(1, 6, 3, generator=generator, dtype=torch.float64)
    norms = lambda p: p.norm(dim=-1)
    assert_equivariant(norms, {"p": (p, "points")}, "scalars", atol=1e-12)
    with pytest.raises(AssertionError):
        assert_equivariant(norms, {"p": (p, "points")}, "scalars", translation=True)


def test_error_value_matches_hand_computation():
    # f(x) = x + e_x is off by exactly (R - I) e_x for every rotation R.
    x = torch.zeros(1, 1, 3, 1, dtype=torch.float64)
    e = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    f = lambda x: x + e.view(1, 1, 3, 1)
    Rs = rotation_group("O", dtype=torch.float64)
    rep = equivariance_report(f, {"x": (x, "vectors")}, "vectors", rotations=Rs)
    expected = ((Rs @ e) - e).abs().max(dim=-1).values
    torch.testing.assert_close(rep.max_abs[:, 0], expected.float())
    # Relative to |f(x)| = 1, per vector: |R e - e|.
    torch.testing.assert_close(rep.rel_max[:, 0], (Rs @ e - e).norm(dim=-1).float())
    assert equivariance_error(f, {"x": (x, "vectors")}, "vectors", rotations=Rs) == 2.0


def test_rotates_in_float64_and_leaves_module_untouched(generator):
    lin = torch.nn.Linear(3, 3, bias=False)
    with torch.no_grad():
        lin.weight.copy_(torch.eye(3) * 2)

    class M(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = lin

        def forward(self, p):
            assert p.dtype == torch.float64
            return self.lin(p)

    p = torch.randn(2, 5, 3, generator=generator)  # float32 in, float64 inside
    m = M()
    assert_equivariant(m, {"p": (p, "points")}, "points", atol=1e-12, generator=generator)
    assert m.lin.weight.dtype == torch.float32


def test_fp32_evaluation_has_fp32_sized_error(generator):
    x = _vec(generator)
    w = torch.randn(5, 3, generator=generator, dtype=torch.float64)
    f = lambda x, w: torch.einsum("oc,bcdn->bodn", w, x)
    inputs = {"x": (x, "vectors"), "w": (w, "scalars")}
    err32 = equivariance_error(f, inputs, "vectors", dtype=torch.float32, generator=generator)
    err64 = equivariance_error(f, inputs, "vectors", generator=generator)
    assert err64 < 1e-13 < 1e-8 < err32 < 1e-4


def test_input_dtype_passes_float64_inputs_to_a_float32_module(generator):
    seen = []

    class M(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(()))

        def forward(self, p):
            seen.append((p.dtype, self.w.dtype))
            centred = p - p.mean(1, keepdim=True)  # in float64, then cast: as the field
            return centred.to(self.w.dtype) * self.w

    p = torch.randn(2, 50, 3, generator=generator, dtype=torch.float64) * 0.05 + 0.7
    kw = dict(rotations="random", translation=True, dtype=torch.float32, generator=generator)
    e64 = equivariance_report(M(), {"p": (p, "points")}, "vectors", input_dtype=torch.float64, **kw)
    e32 = equivariance_report(M(), {"p": (p, "points")}, "vectors", **kw)
    assert set(seen) == {(torch.float64, torch.float32), (torch.float32, torch.float32)}
    # rounding a 0.7 m cloud in float32 costs ~6e-8 m; centring in float64 first does not
    assert float(e64.max_abs.max()) < 1e-8 < float(e32.max_abs.max()) < 1e-5


def test_bad_arguments():
    x = torch.zeros(1, 2, 3, 4)
    with pytest.raises(InputError, match="unknown kind"):
        equivariance_error(lambda x: x, {"x": (x, "spinor")}, "vectors")
    with pytest.raises(InputError, match="vectors"):
        equivariance_error(lambda x: x, {"x": (torch.zeros(1, 2, 4), "vectors")}, "vectors")
    with pytest.raises(InputError, match="outputs"):
        equivariance_error(lambda x: (x, x), {"x": (x, "vectors")}, "vectors")
    with pytest.raises(InputError, match="rotations"):
        equivariance_error(lambda x: x, {"x": (x, "vectors")}, "vectors", rotations="I")
