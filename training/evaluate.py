"""evaluate.py: validation figures of a model on cached shapes, with predicted pruning.

Per shape (a fixed rotation, 30k clean input points, optional Gaussian noise; the input
normals are the clean ones unless ``estimate_normals``, which takes them from
:func:`crossgen.normals.estimate_normals` of the (noisy) input points, whose signs the
model's own SDF then corrects in :data:`crossgen.runtime.REFINE_ROUNDS` rounds, as the
runtime's pipeline does for a cloud without normals; ``refine_normals`` sets the rounds):

- ``ae_teacher_aniso`` / ``ae_teacher_all``: :func:`crossgen.metrics.angular_error` of the
  predicted direction against the teacher cross field ``(u, n x u)``, over anisotropic
  points (:func:`crossgen.metrics.anisotropic_mask`) and over all points
- ``ae_pd_aniso``: the same against the principal directions ``(d1, n x d1)``
- ``ae_teacher_aniso_head``: as ``ae_teacher_aniso`` for the head's own directions; the
  other AE figures are of the field the runtime returns, the head's directions at the input
  points averaged by :func:`crossgen.field_smoothing.smooth_learned_field` and read at the
  evaluated points, which are input points (:func:`input_rows`) with the input's normals
  (``smoothing`` wide, weighted by the squared definiteness; ``smoothing=0``: the head's;
  ``None``: the runtime's default, a width from the input cloud's estimated noise,
  :func:`crossgen.field_smoothing.smoothing_length`)
- ``ae_teacher_curved``: as ``ae_teacher_aniso`` without the anisotropic points on flat
  parts (``|k1| + |k2| <`` :data:`FLAT_CURVATURE`: there the curvature is round-off, its
  ratio passes the anisotropy test and its directions are noise); ``flat_share``: the share
  of the anisotropic points left out
- ``sdf_mae``: mean ``|sdf_pred - sdf|`` over shell queries with a voxel corner present
  (``sdf_missing`` is the share without one, left out of the mean)
- ``iou``: occupancy IoU of the predicted last-level voxels against the ground truth
- ``by_family``: ``{family: {"shapes", "points", "ae_teacher_aniso",
  "ae_teacher_aniso_head", "ae_teacher_curved"}}`` over the anisotropic points of each
  family (:func:`training.data.family`: the procedural family, or ``mesh`` for the shared meshes);
  ``by_shape``: ``{shape id: ae_teacher_aniso}``
- ``exact`` (with ``exact=True``, ``--exact``): the paper's protocol, AE against the exact
  principal directions of the procedural shapes' implicit functions
  (:mod:`training.exact_directions`) at the same points, for the runtime's field (``ae_*``),
  the head (``ae_*_head``) and the cache's teacher ``u`` (``ae_*_teacher``, the reference's
  own quality), over ``aniso``: the points anisotropic for the exact curvatures
  (:func:`crossgen.metrics.anisotropic_mask`), and ``curved``: session 11's clearly curved
  points (exact anisotropy above :data:`EXACT_CURVED_ANISOTROPY` and ``|k1| + |k2| >``
  :data:`EXACT_CURVED_CURVATURE`); only ``valid`` points count (the exact directions are
  defined there and the exact normal is within 18 degrees of the cached one,
  :data:`EXACT_NORMAL_AGREEMENT`). Pooled over the procedural shapes, ``all`` (also the
  shared meshes that have a reference: their directions estimated on the mesh by
  :func:`training.exact_directions.mesh_principal`, valid where it is stable, for meshes
  that pass :func:`~training.exact_directions.mesh_rule`), ``by_family`` and ``by_shape``
  (a mesh reference's rows marked ``"reference"``), each with the counts (``points``
  evaluated, ``valid``, ``aniso_points``, ``curved_points``, and ``shapes``);
  ``not_available`` is ``{shape id: reason}`` for the shapes without a reference (coarse
  meshes) or whose cache is not the rebuilt shape; ``headline_points``, ``ae_headline`` and
  ``ae_headline_reference``: the headline's own reading (against the teacher, over the
  teacher-anisotropic points) where the reference is valid, of the field and of the
  reference's directions (:func:`headline_rows`): with exact directions, the lowest figure
  the teacher reading can give a field that is right

Figures are pooled over points (AE, SDF) and averaged over shapes (IoU).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from crossgen import metrics, sparse
from crossgen.field_smoothing import noise_level, smooth_learned_field, smoothing_length
from crossgen.runtime import REFINE_ROUNDS, combine_crosses, tangent_unit
from training import data, occupancy

# |k1| + |k2| below this (unit cube, a radius of curvature over 10 cube sides) is a flat part
FLAT_CURVATURE = 0.1
# session 11's "clearly curved" points of the exact figure: exact anisotropy above this and
# |k1| + |k2| above EXACT_CURVED_CURVATURE (unit cube of the draw)
EXACT_CURVED_ANISOTROPY = 0.5
EXACT_CURVED_CURVATURE = 1.0
# the exact normal within 18 degrees of the cached sample's (the projection kept its sheet)
EXACT_NORMAL_AGREEMENT = 0.95
# the cache's samples of a shape lie on its rebuilt mesh to float32 round-off
ON_MESH = 1e-5


def direction_np(raw: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`training.cross_output.direction` and :func:`~training.cross_output.definiteness`
    on numpy arrays: ``raw (k, 3 | 6)``, normals ``n (k, 3)`` -> float64 ``(k, 3), (k,)``."""
    import torch

    from training.cross_output import definiteness, direction

    r, nt = torch.from_numpy(raw.astype(np.float64)), torch.from_numpy(n.astype(np.float64))
    return tangent_unit(direction(r, nt).numpy(), n), definiteness(r, nt).numpy()


def _mean(x: np.ndarray) -> float:
    """Mean of ``x (k,)``, NaN when empty."""
    return float(x.mean()) if len(x) else float("nan")


def breakdown(ids: list[str], ae: np.ndarray, head: np.ndarray, aniso: np.ndarray,
              curved: np.ndarray) -> tuple[dict, dict]:  # fmt: skip
    """Per-family and per-shape AE of pooled per-shape arrays.

    ``ids`` has one shape id per list entry of ``ae``, ``head`` (AE of the runtime's field
    and of the head, ``(k_i,)`` each), ``aniso`` and ``curved`` (masks ``(k_i,)``).
    Returns ``(by_family, by_shape)`` as in the module docstring.
    """
    by_shape = {sid: _mean(a[m]) for sid, a, m in zip(ids, ae, aniso, strict=True)}
    by_family: dict = {}
    for fam in dict.fromkeys(data.family(s) for s in ids):
        sel = [i for i, s in enumerate(ids) if data.family(s) == fam]
        pool = {k: np.concatenate([v[i] for i in sel]) for k, v in
                {"ae": ae, "head": head, "aniso": aniso, "curved": curved}.items()}  # fmt: skip
        m, c = pool["aniso"], pool["curved"]
        by_family[fam] = {
            "shapes": len(sel),
            "points": int(m.sum()),
            "ae_teacher_aniso": _mean(pool["ae"][m]),
            "ae_teacher_aniso_head": _mean(pool["head"][m]),
            "ae_teacher_curved": _mean(pool["ae"][c]),
        }
    return by_family, by_shape


def draw_rows(dataset, i: int, rng: np.random.Generator, item: dict, noise: float = 0.0):
    """The cached sample behind an un-augmented ``dataset.draw(i, rng, noise)`` (``rng``: a
    fresh generator seeded as the draw's), its rotation and the rows of its input points,
    by replaying the draw's random numbers (:meth:`training.data.CrossGenDataset.draw`).

    Returns ``(sample, R (3, 3), keep (m,) int64)``: ``item["input_points"]`` are the rows
    ``keep`` of ``sample["points"]`` rotated by ``R`` and fitted (plus the noise). Raises
    RuntimeError if the replay does not reproduce ``item``'s input points exactly.
    """
    sample = dataset.load(i)
    R = data.random_rotation(rng)
    points = data.orient({k: sample[k] for k in ("points", "query", "sdf")}, R)["points"]
    count = min(len(points), 30_000)
    keep = np.sort(rng.choice(len(points), count, replace=False))
    pts = points[keep] + rng.normal(scale=noise, size=(count, 3))
    pts = np.clip(pts, -0.5, 0.5 - 1e-6).astype(np.float32)
    if not np.array_equal(pts, item["input_points"]):
        raise RuntimeError(f"replaying the draw of {item['id']} did not give its input points")
    return sample, R, keep


def exact_errors(dataset, i: int, rng: np.random.Generator, item: dict, at: np.ndarray,
                 fields: dict[str, np.ndarray], noise: float = 0.0) -> dict | str:  # fmt: skip
    """Per-point AE of ``fields`` against the principal directions at ``item``'s evaluated
    points: the exact ones of a procedural shape's implicit function, or a shared mesh's
    estimate where it has one (:func:`training.exact_directions.reference_shape`).

    Parameters
    ----------
    dataset, i, rng, item, noise : as :func:`draw_rows`
    at : (k,) rows of the input points that are ``item["cf_points"]`` (:func:`input_rows`)
    fields : ``{name: (k, 3) directions}`` at those points, draw frame

    Returns
    -------
    ``{name: (k,) AE}`` plus the masks ``"valid"``, ``"aniso"``, ``"curved"`` ``(k,) bool``
    (both within ``valid``), computed at the clean cached positions, ``"reference"``
    (``"implicit"`` or the mesh estimator) and ``"direction"`` ``(k, 3)``, the reference's
    first principal direction (draw frame); the reason (str) where the shape has no
    reference (:class:`training.exact_directions.NoReference`) or its cache is not the
    rebuilt shape, and for an augmented ``dataset`` (whose draws are not replayed).
    """
    from crossgen.curvature import anisotropy
    from training.exact_directions import NoReference, reference_shape

    if dataset.aug is not None:
        return "augmented draws are not replayed"
    try:
        shape = reference_shape(item["id"])
    except NoReference as exc:
        return str(exc)
    sample, R, keep = draw_rows(dataset, i, rng, item, noise)
    X = sample["points"][keep[at]].astype(np.float64)
    if not len(X):
        return "the cached points are not on the rebuilt shape"
    distance, p = shape.distance_and_principal(X)
    if distance.max() > ON_MESH:
        return "the cached points are not on the rebuilt shape"
    scale = data.fitting(sample["points"], R)[1]
    k1, k2 = p.k1 / scale, p.k2 / scale
    d1, d2 = p.d1 @ R.T, p.d2 @ R.T
    agree = np.einsum("ij,ij->i", p.normal @ R.T, item["cf_normals"].astype(np.float64))
    valid = p.valid & (agree > EXACT_NORMAL_AGREEMENT)
    curved = (anisotropy(k1, k2) > EXACT_CURVED_ANISOTROPY) & (
        np.abs(k1) + np.abs(k2) > EXACT_CURVED_CURVATURE
    )
    out = {name: metrics.angular_error(a, d1, d2) for name, a in fields.items()}
    aniso = valid & metrics.anisotropic_mask(k1, k2)
    return {**out, "valid": valid, "aniso": aniso, "curved": valid & curved,
            "reference": shape.reference, "direction": d1}  # fmt: skip


def headline_rows(row: dict, u: np.ndarray, n: np.ndarray, aniso: np.ndarray,
                  ae_field: np.ndarray) -> dict:  # fmt: skip
    """The headline's reading at the points of an :func:`exact_errors` dict ``row``: the
    mask ``"headline"`` (the teacher-anisotropic points ``aniso (k,)`` where the reference
    is valid), ``"field_vs_teacher"`` (``ae_field (k,)``, the field's AE against the
    teacher) and ``"reference_vs_teacher"``, the reference's own direction scored as the
    headline scores the field, against the teacher cross ``(u, n x u)`` (``u, n (k, 3)``).
    Where the reference is exact, that is the teacher reading's floor: a field equal to the
    principal directions scores it."""
    d = tangent_unit(row["direction"], n)
    return {"headline": row["valid"] & aniso, "field_vs_teacher": ae_field,
            "reference_vs_teacher": metrics.angular_error(d, u, np.cross(n, u))}  # fmt: skip


def exact_figures(rows: list[dict]) -> dict:
    """Pooled figures of :func:`exact_errors`' dicts (fields ``"field"``, ``"head"`` and
    ``"teacher"``) with :func:`headline_rows`' entries: ``{"shapes", "points", "valid",
    "aniso_points", "ae_aniso", "ae_aniso_head", "ae_aniso_teacher", "curved_points",
    "ae_curved", ..., "headline_points", "ae_headline", "ae_headline_reference"}``, the last
    two over the ``headline`` points: the field and the reference against the teacher."""
    keys = ("field", "head", "teacher", "valid", "aniso", "curved", "headline",
            "field_vs_teacher", "reference_vs_teacher")  # fmt: skip
    pool = {k: np.concatenate([r[k] for r in rows]) if rows else np.zeros(0, dtype=bool)
            for k in keys}  # fmt: skip
    out = {"shapes": len(rows), "points": len(pool["valid"]), "valid": int(pool["valid"].sum())}
    for part in ("aniso", "curved"):
        m = pool[part]
        out[f"{part}_points"] = int(m.sum())
        for name, suffix in (("field", ""), ("head", "_head"), ("teacher", "_teacher")):
            out[f"ae_{part}{suffix}"] = _mean(pool[name][m])
    m = pool["headline"]
    out["headline_points"] = int(m.sum())
    out["ae_headline"] = _mean(pool["field_vs_teacher"][m])
    out["ae_headline_reference"] = _mean(pool["reference_vs_teacher"][m])
    return out


def _marked_figures(rows: list[dict]) -> dict:
    """:func:`exact_figures` of ``rows``, with ``"reference"`` naming the mesh estimator
    where the rows' reference is not the implicit function."""
    out = exact_figures(rows)
    mesh = sorted({r["reference"] for r in rows} - {"implicit"})
    return {**out, "reference": "; ".join(mesh)} if mesh else out


def exact_breakdown(ids: list[str], rows: list[dict | str]) -> dict:
    """The ``exact`` entry of :func:`evaluate`'s dict: :func:`exact_figures` pooled over the
    procedural shapes (exact directions of their implicit functions), ``"all"`` over every
    shape with a reference (the shared meshes' estimate too), per family and per shape
    (rows of a mesh reference marked with ``"reference"``), and ``not_available``
    (``{shape id: reason}``). ``ids (s,)`` and ``rows (s,)`` (:func:`exact_errors`' dict,
    or the reason) are per shape."""
    have = [(s, r) for s, r in zip(ids, rows, strict=True) if not isinstance(r, str)]
    out = exact_figures([r for _, r in have if r["reference"] == "implicit"])
    out["all"] = exact_figures([r for _, r in have])
    out["not_available"] = {s: r for s, r in zip(ids, rows, strict=True) if isinstance(r, str)}
    families = dict.fromkeys(data.family(s) for s, _ in have)
    out["by_family"] = {
        fam: _marked_figures([r for s, r in have if data.family(s) == fam]) for fam in families
    }
    out["by_shape"] = {s: _marked_figures([r]) for s, r in have}
    return out


def input_rows(cloud: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Rows of ``cloud (n, 3)`` that hold ``points (k, 3)`` (each point is one of the
    cloud's, as :func:`training.data.prepare` draws the cross-field points): ``(k,) int64``.
    Raises ValueError if a point is not in the cloud."""
    from scipy.spatial import cKDTree

    dist, rows = cKDTree(cloud).query(points)
    if len(dist) and dist.max() > 1e-6:
        raise ValueError(f"evaluated point not among the input points (off by {dist.max():.3g})")
    return rows.astype(np.int64)


def _field(model, cloud, at, queries, smoothing, device: str = "cpu", rotations: int = 1,
           refine_normals: int = 0):  # fmt: skip
    """The head on input ``cloud = (points (n, 3), normals (n, 3))`` at its own points, and
    the runtime's field there (the directions smoothed together, ``smoothing`` wide or, if
    None, as wide as the runtime makes it for ``cloud``); returns ``head[at], field[at]``
    and :func:`training.model.reconstruct`'s dict (SDF at ``queries``, the width used at
    ``"smoothing"``). With ``rotations > 1`` the head's directions are the passes' crosses
    combined by :func:`crossgen.runtime.combine_crosses`. With ``refine_normals`` rounds,
    ``reconstruct`` first corrects the cloud's normals by the model's SDF
    (:func:`training.model.refine_normals_torch`), and the heads and the solve use them."""
    from training.model import reconstruct

    points = cloud[0]
    if smoothing is None:
        smoothing = smoothing_length(noise_level(points))
    out = reconstruct(model, *cloud, points, queries, device=device, rotations=rotations,
                      refine_normals=refine_normals)  # fmt: skip
    out["smoothing"] = smoothing
    if "normals" in out:
        normals = out["normals"]
    else:
        normals = np.asarray(cloud[1], dtype=np.float64)
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if "cf_passes" in out:
        a, strength = zip(*(direction_np(raw, normals) for raw in out["cf_passes"]), strict=True)
        a, strength = combine_crosses(np.stack(a), np.stack(strength), normals)
    else:
        a, strength = direction_np(out["cf"], normals)
    u = smooth_learned_field(points, normals, a, strength, smoothing) if smoothing else a
    return a[at], u[at], out


def evaluate(
    model, dataset, n_shapes: int = 12, noise: float = 0.0, seed: int = 0,
    smoothing: float | None = None, estimate_normals: bool = False, rotations: int = 1,
    refine_normals: int | None = None, exact: bool = False,
) -> dict:  # fmt: skip
    """Validation figures of ``model`` on the first ``n_shapes`` shapes of ``dataset``.

    Parameters
    ----------
    model : :class:`training.model.CrossGen`
    dataset : :class:`training.data.CrossGenDataset` built with ``aug=None``
    n_shapes : shapes to use
    noise : Gaussian noise std on the input points (unit cube; 0.01 is "1 %")
    seed : seed of the rotations and point subsets
    smoothing : width of the runtime's field averaging (0: none; None: the runtime's
        noise-adaptive width; ``"smoothing"`` reports the mean width over the shapes)
    estimate_normals : input normals estimated from the input points (else the clean ones)
    rotations : passes of the test-time rotation ensemble (1: the plain pass;
        :func:`training.model.reconstruct`)
    refine_normals : rounds of SDF-guided sign correction of the input normals
        (:func:`training.model.refine_normals_torch`); None: as the runtime's pipeline,
        :data:`crossgen.runtime.REFINE_ROUNDS` with ``estimate_normals``, else 0
    exact : also the AE against the procedural shapes' exact principal directions and the
        fine shared meshes' estimated ones (``"exact"``, :func:`exact_breakdown`; about 0.3 s
        CPU a procedural shape, 11-17 % of the rest, and 3-7 s wall a shared mesh of
        12k-50k faces, 30 s the 100k-face scorpion, at load 7)

    Returns
    -------
    dict of floats (keys in the module docstring) plus ``shapes``
    """
    if refine_normals is None:
        refine_normals = REFINE_ROUNDS if estimate_normals else 0
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    ae_t, ae_h, ae_pd, aniso, flat, sdf_err, sdf_miss, ious = [], [], [], [], [], [], [], []
    widths, ids, exact_rows = [], [], []
    for i in range(min(n_shapes, len(dataset))):
        item = dataset.draw(i, np.random.default_rng([seed, 7, i]), noise=noise)
        cloud = (item["input_points"], item["input_normals"])
        if estimate_normals:
            from crossgen.normals import estimate_normals as estimate

            cloud = (cloud[0], estimate(cloud[0].astype(np.float64)).astype(np.float32))
        # the evaluated points are input points, so the field is solved on the input cloud
        # alone and read there, with the cloud's own (clean or estimated) normals, as the
        # runtime's pipeline solves it
        at = input_rows(cloud[0], item["cf_points"])
        head, a, out = _field(
            model, cloud, at, item["sdf_points"], smoothing, str(device), rotations,
            refine_normals,
        )  # fmt: skip
        widths.append(out["smoothing"])
        ids.append(item["id"])
        n = item["cf_normals"].astype(np.float64)
        u = tangent_unit(item["cf_u"].astype(np.float64), n)
        d1 = tangent_unit(item["cf_pd1"].astype(np.float64), n)
        ae_t.append(metrics.angular_error(a, u, np.cross(n, u)))
        ae_h.append(metrics.angular_error(head, u, np.cross(n, u)))
        ae_pd.append(metrics.angular_error(a, d1, np.cross(n, d1)))
        k = item["cf_k"].astype(np.float64)
        aniso.append(metrics.anisotropic_mask(k[:, 0], k[:, 1]))
        if exact:
            rng = np.random.default_rng([seed, 7, i])
            fields = {"field": a, "head": head, "teacher": u}
            row = exact_errors(dataset, i, rng, item, at, fields, noise)
            if not isinstance(row, str):
                row |= headline_rows(row, u, n, aniso[-1], ae_t[-1])
            exact_rows.append(row)
        flat.append(np.abs(k).sum(axis=1) < FLAT_CURVATURE)
        ok = ~out["sdf_missing"]
        sdf_err.append(np.abs(out["sdf"][ok] - item["sdf"][ok]))
        sdf_miss.append(out["sdf_missing"])
        pred = sparse.keys(out["coords"].astype(np.int64))
        ious.append(occupancy.iou(pred, item["gt_keys"]))
    if was_training:
        model.train()
    curved = [m & ~f for m, f in zip(aniso, flat, strict=True)]
    by_family, by_shape = breakdown(ids, ae_t, ae_h, aniso, curved)
    ae_t, ae_pd, aniso = np.concatenate(ae_t), np.concatenate(ae_pd), np.concatenate(aniso)
    ae_h, curved = np.concatenate(ae_h), np.concatenate(curved)
    return {
        "shapes": len(ious),
        "noise": noise,
        "estimated_normals": estimate_normals,
        "rotations": rotations,
        "refine_normals": refine_normals,
        "smoothing": float(np.mean(widths)),
        "smoothing_adaptive": smoothing is None,
        "ae_teacher_aniso": float(ae_t[aniso].mean()) if aniso.any() else float("nan"),
        "ae_teacher_aniso_head": float(ae_h[aniso].mean()) if aniso.any() else float("nan"),
        "ae_teacher_all": float(ae_t.mean()),
        "ae_pd_aniso": float(ae_pd[aniso].mean()) if aniso.any() else float("nan"),
        "ae_teacher_curved": float(ae_t[curved].mean()) if curved.any() else float("nan"),
        "flat_share": float(1.0 - curved.sum() / aniso.sum()) if aniso.any() else float("nan"),
        "sdf_mae": float(np.concatenate(sdf_err).mean()),
        "sdf_missing": float(np.concatenate(sdf_miss).mean()),
        "iou": float(np.mean(ious)),
        "by_family": by_family,
        "by_shape": by_shape,
        **({"exact": exact_breakdown(ids, exact_rows)} if exact else {}),
    }


def evaluate_analytic(
    model, names=None, noise: float = 0.0, n_points: int = 30_000, n_eval: int = 4096,
    seed: int = 0, baseline: bool = True, smoothing: float | None = None, rotations: int = 1,
    refine_normals: int | None = None,
) -> dict:  # fmt: skip
    """AE against exact principal directions on :mod:`crossgen.analytic` shapes (never
    in the training data), side by side with libigl ``principal_curvature`` on the mesh.

    Parameters
    ----------
    model : :class:`training.model.CrossGen`
    names : analytic shape names (default all of :data:`crossgen.analytic.SHAPES`)
    noise : Gaussian noise std on the input points and, for libigl, on the mesh vertices
        (unit-cube frame); with noise the model gets normals from
        :func:`crossgen.normals.estimate_normals` of the noisy points
    n_points, n_eval : input points, and evaluated points among them
    smoothing : width of the runtime's field averaging over the input points (0: none;
        None: the runtime's noise-adaptive width)
    rotations : passes of the test-time rotation ensemble (1: the plain pass)
    refine_normals : rounds of SDF-guided sign correction of the estimated normals; None:
        as the pipeline, :data:`crossgen.runtime.REFINE_ROUNDS` with noise (where the
        normals are estimated), else 0

    Returns
    -------
    ``{name: {"model_ae_aniso", "head_ae_aniso", "igl_ae_aniso"}}`` plus ``"mean"`` over
    shapes (``model``: the runtime's field, ``head``: the head's own directions)
    """
    from crossgen import analytic, curvature, normalize, normals, sample

    if refine_normals is None:
        refine_normals = REFINE_ROUNDS if noise > 0 else 0
    model.eval()
    rng = np.random.default_rng(seed)
    res: dict = {}
    for name in names or analytic.SHAPES:
        shape = analytic.make_shape(name, faces=30_000, seed=seed + 100)
        norm = normalize.Normalization.fit(shape.V)
        pts, nrm, _ = sample.sample_surface(shape.V, shape.F, n_points, seed=seed)
        p_in = norm.apply(pts) + rng.normal(scale=noise, size=pts.shape)
        n_in = normals.estimate_normals(p_in) if noise > 0 else nrm
        sel = rng.choice(n_points, n_eval, replace=False)
        head, a, _ = _field(
            model, (p_in, n_in), sel, p_in[sel[:16]], smoothing, "cpu", rotations, refine_normals
        )
        k1, k2, d1, d2 = shape.principal(pts[sel])
        mask = metrics.anisotropic_mask(k1, k2)
        row = {
            "model_ae_aniso": float(metrics.angular_error(a, d1, d2)[mask].mean()),
            "head_ae_aniso": float(metrics.angular_error(head, d1, d2)[mask].mean()),
        }
        if baseline:
            Vn = norm.apply(shape.V) + rng.normal(scale=noise, size=shape.V.shape)
            _, _, e1, _ = curvature.igl_vertex_curvature(Vn, shape.F)
            k1v, k2v, t1, t2 = shape.principal(shape.V)
            mv = metrics.anisotropic_mask(k1v, k2v)
            row["igl_ae_aniso"] = float(metrics.angular_error(e1, t1, t2)[mv].mean())
        res[name] = row
    keys = next(iter(res.values())).keys()
    res["mean"] = {k: float(np.mean([r[k] for r in res.values()])) for k in keys}
    return res


def parser() -> argparse.ArgumentParser:
    """The command line of :func:`main`; ``--data`` defaults to
    :data:`training.data.DEFAULT_CACHE`, the documented teacher."""
    p = argparse.ArgumentParser(prog="python -m training.evaluate")
    p.add_argument("checkpoint")
    p.add_argument("--data", default=data.DEFAULT_CACHE, help="cache folder")
    p.add_argument("--shapes", type=int, default=24)
    p.add_argument("--noise", type=float, default=0.0)
    help = "validation: input normals estimated from the points (default: the clean ones)"
    p.add_argument("--estimate-normals", action="store_true", help=help)
    p.add_argument("--analytic", action="store_true", help="analytic shapes, exact directions")
    help = "width of the runtime's field averaging (0: the head's own directions; default:"
    help += " the runtime's, from the input's estimated noise)"
    p.add_argument("--smoothing", type=float, default=None, help=help)
    help = "cached shapes (train: to tune settings away from the validation shapes)"
    p.add_argument("--split", default="validation", choices=["validation", "train"], help=help)
    help = "passes of the test-time rotation ensemble (1: the plain pass; at most 4)"
    p.add_argument("--rotations", type=int, default=1, help=help)
    help = "rounds of SDF-guided sign correction of the input normals (default: as the"
    help += " runtime's pipeline, crossgen.runtime.REFINE_ROUNDS where normals are estimated:"
    help += " --estimate-normals, or --analytic with noise; else 0)"
    p.add_argument("--refine-normals", type=int, default=None, help=help)
    help = "validation: also the AE against the procedural shapes' exact principal directions"
    help += ' and the fine shared meshes\' estimated ones (the "exact" entry; about 0.3 s'
    help += " more CPU a procedural shape, 3-30 s a mesh of 12k-100k faces)"
    p.add_argument("--exact", action="store_true", help=help)
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m training.evaluate CKPT [--data DIR] [--noise 0.01] [--analytic]
    [--smoothing L] [--split train] [--exact]`` (:func:`parser`)."""
    from training.model import load_model

    args = parser().parse_args(argv)
    model = load_model(args.checkpoint)
    if args.analytic:
        res = evaluate_analytic(
            model, noise=args.noise, smoothing=args.smoothing, rotations=args.rotations,
            refine_normals=args.refine_normals,
        )  # fmt: skip
        print(json.dumps(res, indent=1))
        return 0
    split = json.loads(data.SPLIT_FILE.read_text())
    ds = data.CrossGenDataset(args.data, split[args.split], model.cfg, aug=None)
    print(
        json.dumps(
            evaluate(
                model,
                ds,
                args.shapes,
                args.noise,
                smoothing=args.smoothing,
                estimate_normals=args.estimate_normals,
                rotations=args.rotations,
                refine_normals=args.refine_normals,
                exact=args.exact,
            ),
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
