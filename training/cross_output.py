"""cross_output.py: what the cross-field head outputs, and the unit direction it stands for.

Two outputs (``ModelConfig.cf_output``):

- ``"vector"`` (the paper): one raw direction ``m (n, 3)``; the cross is ``(a, n x a)``
  with ``a`` the unit tangent projection of ``m``.
- ``"tensor"``: a symmetric 3x3 tensor ``T`` as 6 numbers ``(n, 6)`` in the order
  xx, yy, zz, xy, xz, yz (:data:`crossgen.sparse.MOMENT_PAIRS`); the cross is the pair of
  eigenvectors of ``T`` restricted to the tangent plane. This is a line field (2-fold
  symmetric), so it can be an equivariant function of the local geometry: a patch that is
  symmetric under a half turn about its normal (every quadric patch is) maps to itself, so
  an exactly equivariant single *vector* there must be zero, while a tensor need not be.
  It is also what a linear filter of normals gives (curvature is a derivative of the
  normal), which makes it learnable: docs/MODEL.md has the measurements.

Functions here are the one definition of both; the ONNX export wraps
:func:`direction` so the runtime gets unit tangent directions from the graph.
"""

from __future__ import annotations

import torch
from torch import Tensor


def tangent_unit(m: Tensor, n: Tensor, eps: float = 1e-8) -> Tensor:
    """Project ``m (n, 3)`` into the planes of unit normals ``n (n, 3)`` and normalise."""
    a = m - (m * n).sum(1, keepdim=True) * n
    return a / (a.norm(dim=1, keepdim=True) + eps)


def tangent_frame(n: Tensor) -> tuple[Tensor, Tensor]:
    """Orthonormal tangent vectors ``e1, e2 (n, 3)`` of unit normals ``n (n, 3)``.

    Branchless orthonormal basis (Duff et al. 2017): ``(e1, e2, n)`` is right-handed and
    smooth except across ``n_z = 0``, where it switches; the directions built from it here
    do not depend on the choice of frame.
    """
    s = torch.where(n[:, 2] >= 0, 1.0, -1.0).to(n.dtype)
    a = -1.0 / (s + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    e1 = torch.stack([1.0 + s * n[:, 0] ** 2 * a, s * b, -s * n[:, 0]], 1)
    e2 = torch.stack([b, s + n[:, 1] ** 2 * a, -n[:, 1]], 1)
    return e1, e2


def symmetric(t: Tensor) -> Tensor:
    """``(n, 6)`` xx, yy, zz, xy, xz, yz -> symmetric ``(n, 3, 3)``."""
    xx, yy, zz, xy, xz, yz = t.unbind(1)
    rows = [torch.stack(r, 1) for r in ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))]
    return torch.stack(rows, 1)


def tangent_block(t: Tensor, n: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Frame ``e1, e2 (n, 3)`` of normals ``n`` and ``x, y (n,)`` of
    ``T = symmetric(t (n, 6))``: the tangent block ``[[a, b], [b, c]]`` of ``T`` in the
    frame as ``z = x + i y = (a - c) + 2 i b`` (the same for ``T`` and its tangent traceless
    part :func:`tangent_traceless`, which differ by multiples of ``P`` and ``n n^T``)."""
    e1, e2 = tangent_frame(n)
    T = symmetric(t)
    te1, te2 = (T @ e1.unsqueeze(2)).squeeze(2), (T @ e2.unsqueeze(2)).squeeze(2)
    x = (e1 * te1).sum(1) - (e2 * te2).sum(1)
    y = 2.0 * (e2 * te1).sum(1)
    return e1, e2, x, y


def tensor_direction(t: Tensor, n: Tensor) -> Tensor:
    """Major tangent eigenvector of ``T = symmetric(t (n, 6))`` at normals ``n (n, 3)``.

    In the frame ``(e1, e2)`` the tangent block ``[[a, b], [b, c]]`` has its major axis
    at half the angle of ``z = (a - c) + 2 i b``, i.e. along ``(|z| + x, y)`` or,
    equivalently and better conditioned when ``x < 0``, ``(y, |z| - x)``. Returns unit
    tangent vectors ``(n, 3)``; where ``T``'s tangent block is isotropic the direction is
    arbitrary.
    """
    e1, e2, x, y = tangent_block(t, n)
    r = torch.sqrt(x * x + y * y + 1e-20)
    c1 = torch.where(x >= 0, x + r, y)
    c2 = torch.where(x >= 0, y, r - x)
    return tangent_unit(c1.unsqueeze(1) * e1 + c2.unsqueeze(1) * e2, n)


def direction(raw: Tensor, n: Tensor) -> Tensor:
    """Unit tangent cross direction ``(n, 3)`` of a head output ``raw`` (``(n, 3)`` vector
    or ``(n, 6)`` tensor) at unit normals ``n (n, 3)``."""
    if raw.shape[1] == 6:
        return tensor_direction(raw, n)
    if raw.shape[1] == 3:
        return tangent_unit(raw, n)
    raise ValueError(f"cross-field head output must have 3 or 6 columns, not {raw.shape[1]}")


def definiteness(raw: Tensor, n: Tensor) -> Tensor:
    """How sharply a head output ``raw (n, 3 | 6)`` defines its direction, ``(n,)``: the
    length of the vector's tangent part, or the tensor's tangent anisotropy ``|A|_F``
    (:func:`tangent_traceless`). Near zero the direction is ill-conditioned."""
    if raw.shape[1] == 6:  # |A|_F^2 = 2 (((a - c) / 2)^2 + b^2) = |z|^2 / 2
        _, _, x, y = tangent_block(raw, n)
        return torch.sqrt(0.5 * (x * x + y * y))
    return (raw - (raw * n).sum(1, keepdim=True) * n).norm(dim=1)


def tangent_traceless(t: Tensor, n: Tensor) -> Tensor:
    """``P T P - tr(P T P) P / 2`` with ``P = I - n n^T``: the part of ``T`` that says
    where the cross points, ``(n, 3, 3)``."""
    eye = torch.eye(3, dtype=t.dtype, device=t.device).unsqueeze(0)
    P = eye - n.unsqueeze(2) * n.unsqueeze(1)
    A = P @ symmetric(t) @ P
    return A - 0.5 * A.diagonal(dim1=1, dim2=2).sum(1)[:, None, None] * P


def combed_target(u: Tensor, n: Tensor, d1: Tensor) -> Tensor:
    """Teacher cross ``(u, n x u)`` as the tensor ``w w^T - (n x w)(n x w)^T``, ``(n, 3, 3)``,
    with ``w`` the one of ``u, n x u`` closer to the principal direction ``d1 (n, 3)``.

    A cross has no unique tensor (a quarter turn flips the sign); combing it to the
    principal curvature direction makes the target unique where the surface is
    anisotropic, which is where the cross follows curvature.
    """
    v = torch.cross(n, u, dim=1)
    closer = (u * d1).sum(1).abs() >= (v * d1).sum(1).abs()
    w = torch.where(closer.unsqueeze(1), u, v)
    z = torch.cross(n, w, dim=1)
    return w.unsqueeze(2) * w.unsqueeze(1) - z.unsqueeze(2) * z.unsqueeze(1)
