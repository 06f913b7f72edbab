"""losses.py: the four loss terms of the paper (L_o, L_cf, L_sdf, L_kl) and their sum.

Cross-field loss (paper eq. ``loss_cf``, after NeurCross): project the raw head output
``m`` into the tangent plane of the ground-truth normal ``n``, normalise it to ``a``,
and with the ground-truth cross ``(mu, nu = n x mu)``

    L_cf = mean(|a . mu| + |a . nu| - 1)      ("paper")

which is 0 exactly when ``a`` is one of the four cross directions (4-fold symmetric).
The smooth alternative ``"cos4"`` writes ``a = cos t mu + sin t nu`` and uses
``(1 - cos 4t) / 2`` with ``cos 4t = c^4 - 6 c^2 s^2 + s^4`` (``c = a.mu``, ``s = a.nu``).
Both work on the direction ``a`` of either head output (:mod:`training.cross_output`).

``"tensor"`` (tensor head only) regresses the tangent traceless part of the head's tensor
onto the teacher cross combed to the principal direction
(:func:`training.cross_output.combed_target`): ``|A - S|_F^2 / 2``, 1 for a zero output,
0 when aligned. Unlike the angle losses it has no saddle at a random start (their
gradient averages to zero over a random initial orientation, because both the cross and
its quarter turn are minima); docs/MODEL.md has the measurements.

``"rosy4"`` (tensor head only, a fine-tuning loss) needs no combing. In the tangent frame
``(e1, e2)`` the traceless part ``A`` of the head's tensor is the complex number
``z = (e1.A.e1 - e2.A.e2) + 2 i e2.A.e1 = r exp(2 i phi)`` (``phi`` its major axis) and the
teacher cross at angle ``theta`` is ``q = 2 exp(4 i theta)``, the same for all four of its
directions. The loss is ``|z^2 / |z| - q|^2 / 4 = (r^2 + 4 - 4 r cos 4(phi - theta)) / 4``,
against ``"tensor"``'s ``(r^2 + 4 - 4 r cos 2(phi - theta)) / 4`` when the combing picks the
arm at ``theta``: 1 for a zero output, 0 when the major axis is either arm with the combed
target's size ``r = 2``, four times the weight on a small angle error, and one target
where the surface is nearly umbilic and the combing flips between the arms.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as Fn

from training.cross_output import combed_target, direction, tangent_block, tangent_traceless

CF_LOSSES = ("paper", "cos4", "tensor", "rosy4")


def cross_field_loss(
    m: Tensor,
    n: Tensor,
    u: Tensor,
    kind: str = "paper",
    mask: Tensor | None = None,
    d1: Tensor | None = None,
) -> Tensor:
    """Symmetric cross-field loss.

    ``m`` raw head output ``(n, 3)`` or ``(n, 6)``, ``n`` unit normals, ``u`` teacher
    direction, ``d1`` principal direction (``"tensor"`` only), all ``(n, 3)``.
    """
    if kind == "tensor":
        if m.shape[1] != 6 or d1 is None:
            raise ValueError("the 'tensor' cross-field loss needs the tensor head and d1")
        diff = tangent_traceless(m, n) - combed_target(u, n, d1)
        return _masked_mean(0.5 * (diff**2).sum((1, 2)), mask)
    if kind == "rosy4":
        if m.shape[1] != 6:
            raise ValueError("the 'rosy4' cross-field loss needs the tensor head")
        return _masked_mean(_rosy4_residual(m, n, u), mask)
    a = direction(m, n)
    v = torch.cross(n, u, dim=1)
    c, s = (a * u).sum(1), (a * v).sum(1)
    if kind == "paper":
        per = c.abs() + s.abs() - 1.0
    elif kind == "cos4":
        per = 0.5 * (1.0 - (c**4 - 6 * c**2 * s**2 + s**4))
    else:
        raise ValueError(f"cross-field loss must be one of {CF_LOSSES}, not {kind!r}")
    return _masked_mean(per, mask)


def _rosy4_residual(m: Tensor, n: Tensor, u: Tensor, eps: float = 1e-6) -> Tensor:
    """Per-point ``|z^2 / |z| - 2 exp(4 i theta)|^2 / 4`` of the ``"rosy4"`` loss, ``(n,)``."""
    e1, e2, x, y = tangent_block(m, n)
    r = torch.sqrt(x * x + y * y + eps * eps)
    qx, qy = (x * x - y * y) / r, 2.0 * x * y / r  # z^2 / |z|
    c, s = (u * e1).sum(1), (u * e2).sum(1)  # the teacher's angle, unnormalised
    t = torch.sqrt(c * c + s * s + eps * eps)
    c, s = c / t, s / t
    c2, s2 = c * c - s * s, 2.0 * c * s
    tx, ty = 2.0 * (c2 * c2 - s2 * s2), 4.0 * c2 * s2  # 2 exp(4 i theta)
    return 0.25 * ((qx - tx) ** 2 + (qy - ty) ** 2)


def occupancy_loss(logits: list[Tensor], targets: list[Tensor]) -> Tensor:
    """Mean over levels of the mean BCE of every spawned child."""
    terms = [
        Fn.binary_cross_entropy_with_logits(x, y) for x, y in zip(logits, targets, strict=True)
    ]
    return torch.stack(terms).mean()


def sdf_loss(pred: Tensor, target: Tensor, scale: float, mask: Tensor | None = None) -> Tensor:
    """Mean ``|pred - target| / scale`` (L1 in units of the shell width)."""
    return _masked_mean((pred - target).abs() / scale, mask)


def kl_loss(mu: Tensor, logvar: Tensor) -> Tensor:
    """Mean over latent voxels of ``KL(N(mu, exp(logvar)) || N(0, 1))`` summed over channels."""
    return (0.5 * (mu**2 + logvar.exp() - 1.0 - logvar)).sum(1).mean()


def _masked_mean(x: Tensor, mask: Tensor | None) -> Tensor:
    if mask is None:
        return x.mean()
    w = mask.to(x.dtype)
    return (x * w).sum() / w.sum().clamp_min(1.0)


def total_loss(out: dict, batch: dict, tcfg, sdf_scale: float) -> tuple[Tensor, dict]:
    """``w_o L_o + w_cf L_cf + w_sdf L_sdf + w_kl L_kl`` and the terms as floats."""
    terms = {
        "occ": occupancy_loss(out["occ_logits"], batch["occ_target"]),
        "cf": cross_field_loss(
            out["cf"],
            batch["cf_normals"],
            batch["cf_u"],
            tcfg.cf_loss,
            batch["cf_valid"],
            batch.get("cf_pd1"),
        ),
        "sdf": sdf_loss(out["sdf"], batch["sdf"], sdf_scale, batch["sdf_valid"]),
        "kl": kl_loss(out["mu"], out["logvar"]),
    }
    loss = (
        tcfg.w_occ * terms["occ"]
        + tcfg.w_cf * terms["cf"]
        + tcfg.w_sdf * terms["sdf"]
        + tcfg.w_kl * terms["kl"]
    )
    return loss, {k: float(v.detach()) for k, v in terms.items()}
