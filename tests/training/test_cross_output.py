"""The cross-field head outputs: tensor direction, frames, combed targets and the losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from crossgen.sparse import MOMENT_PAIRS
from training import cross_output as co
from training.losses import cross_field_loss


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _flat(T: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`training.cross_output.symmetric`: ``(n, 3, 3) -> (n, 6)``."""
    return torch.stack([T[:, i, j] for i, j in MOMENT_PAIRS], 1)


def _random(n: int, seed: int):
    rng = np.random.default_rng(seed)
    normals = _unit(rng.normal(size=(n, 3)))
    normals[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1e-9, -1]]  # frame switch cases
    normals = _unit(normals)
    t = rng.normal(size=(n, 6))
    return torch.from_numpy(t), torch.from_numpy(normals)


def test_tangent_frame_is_orthonormal_and_right_handed() -> None:
    _, n = _random(500, 0)
    e1, e2 = co.tangent_frame(n)
    for a, b in ((e1, e2), (e1, n), (e2, n)):
        assert (a * b).sum(1).abs().max() < 1e-9
    assert ((e1.norm(dim=1) - 1).abs().max()) < 1e-9 and ((e2.norm(dim=1) - 1).abs().max()) < 1e-9
    assert torch.allclose(torch.cross(e1, e2, dim=1), n, atol=1e-9)


def test_tensor_direction_is_the_major_tangent_eigenvector() -> None:
    t, n = _random(400, 1)
    d = co.tensor_direction(t, n).numpy()
    T, N = co.symmetric(t).numpy(), n.numpy()
    P = np.eye(3)[None] - N[:, :, None] * N[:, None, :]
    w, V = np.linalg.eigh(P @ T @ P)
    # eigenvalues of P T P: 0 along n and the two tangent ones; the major tangent one is the
    # largest of the two eigenvectors orthogonal to n
    tangent = np.abs(np.einsum("nij,ni->nj", V, N)) < 0.5
    vals = np.where(tangent, w, -np.inf)
    major = V[np.arange(len(N)), :, vals.argmax(1)]
    np.testing.assert_allclose(np.abs((d * major).sum(1)), 1.0, atol=1e-6)
    np.testing.assert_allclose((d * N).sum(1), 0.0, atol=1e-9)


def test_tensor_direction_is_rotation_equivariant() -> None:
    t, n = _random(300, 2)
    rng = np.random.default_rng(3)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = torch.from_numpy(R * np.sign(np.linalg.det(R)))
    T = co.symmetric(t)
    Tr = R @ T @ R.T
    tr = _flat(Tr)
    a = co.tensor_direction(t, n) @ R.T
    b = co.tensor_direction(tr, n @ R.T)
    np.testing.assert_allclose((a * b).sum(1).abs().numpy(), 1.0, atol=1e-6)


def test_direction_and_definiteness_of_either_output() -> None:
    t, n = _random(50, 4)
    v = t[:, :3]
    a = co.direction(v, n)
    assert torch.allclose(a, co.tangent_unit(v, n))
    assert torch.allclose(co.definiteness(v, n), (v - (v * n).sum(1, keepdim=True) * n).norm(dim=1))
    isotropic = torch.cat([torch.ones(50, 3), torch.zeros(50, 3)], 1).double()  # T = I
    assert co.definiteness(isotropic, n).max() < 1e-9
    with pytest.raises(ValueError, match="3 or 6"):
        co.direction(torch.zeros(5, 4), n[:5])


def _turning_cross(seed: int):
    """200 random normals ``n`` with their tangent frame ``e1, e2``, the angles ``theta`` (200, 1)
    from 0 to 6 rad and the cross ``u = cos theta e1 + sin theta e2``, ``v = n x u``."""
    _, n = _random(200, seed)
    e1, e2 = co.tangent_frame(n)
    theta = torch.linspace(0, 6.0, 200, dtype=torch.float64)[:, None]
    u = torch.cos(theta) * e1 + torch.sin(theta) * e2
    return n, e1, e2, theta, u, torch.cross(n, u, dim=1)


def test_combed_target_and_tensor_loss() -> None:
    n, e1, e2, theta, u, v = _turning_cross(5)
    d1 = torch.cos(theta + 1.2) * e1 + torch.sin(theta + 1.2) * e2  # 1.2 rad: nearer v than u
    S = co.combed_target(u, n, d1)
    # the target's major axis is v (the cross axis nearer d1), |S|_F^2 = 2, traceless, tangent
    assert torch.allclose((S @ v.unsqueeze(2)).squeeze(2), v, atol=1e-9)
    assert torch.allclose((S @ u.unsqueeze(2)).squeeze(2), -u, atol=1e-9)
    assert torch.allclose((S @ n.unsqueeze(2)).squeeze(2), torch.zeros_like(n), atol=1e-9)
    # a head output equal to the target (plus any multiple of n n^T) has zero tensor loss
    out = S + 3.0 * n.unsqueeze(2) * n.unsqueeze(1)
    t = _flat(out)
    assert cross_field_loss(t, n, u, "tensor", d1=d1) < 1e-12
    assert cross_field_loss(torch.zeros_like(t), n, u, "tensor", d1=d1).item() == pytest.approx(1.0)
    # and its direction is a cross axis, so the angle losses are zero too
    assert cross_field_loss(t, n, u, "paper") < 1e-9
    with pytest.raises(ValueError, match="tensor head"):
        cross_field_loss(t[:, :3], n, u, "tensor", d1=d1)


def test_rosy4_loss_needs_no_combing_and_weighs_the_angle() -> None:
    n, e1, e2, theta, u, v = _turning_cross(6)
    S = co.combed_target(u, n, u)  # major axis u
    t = _flat(S + 2.0 * n.unsqueeze(2) * n.unsqueeze(1))
    # zero for either arm as the major axis and for any of the cross's four directions
    for out, teacher in ((t, u), (-t, u), (t, v), (t, -v)):
        assert cross_field_loss(out, n, teacher, "rosy4") < 1e-10
    assert cross_field_loss(torch.zeros_like(t), n, u, "rosy4").item() == pytest.approx(1.0)
    # a turn by d: (8 - 8 cos 4d) / 4, against the tensor loss's (8 - 8 cos 2d) / 4
    d = 0.1
    w = torch.cos(theta + d) * e1 + torch.sin(theta + d) * e2
    tw = _flat(co.combed_target(w, n, w))
    rosy = cross_field_loss(tw, n, u, "rosy4").item()
    tensor = cross_field_loss(tw, n, u, "tensor", d1=u).item()
    assert rosy == pytest.approx(2 - 2 * np.cos(4 * d), rel=1e-6)
    assert tensor == pytest.approx(2 - 2 * np.cos(2 * d), rel=1e-6)
    # finite gradients at a vanishing output
    z = (1e-9 * tw).requires_grad_(True)
    cross_field_loss(z, n, u, "rosy4").backward()
    assert torch.isfinite(z.grad).all()
    with pytest.raises(ValueError, match="tensor head"):
        cross_field_loss(t[:, :3], n, u, "rosy4")


def test_tensor_definiteness_is_the_frobenius_norm_of_the_tangent_part() -> None:
    t, n = _random(300, 7)
    ref = co.tangent_traceless(t, n).flatten(1).norm(dim=1)
    assert torch.allclose(co.definiteness(t, n), ref, atol=1e-12)
