"""Storage of a version's ``pose`` and ``similarity`` stages.

``pose``: see :func:`write_pose`.

``similarity``:
``projections (frame, component)`` float32; ``depth_fill (y, x)``; per block
``blocks/<modality>-<level>/{mean, components, variance}``; the global level
``global_components (score, component)``, ``global_variance``, ``score_mean``.
Attributes: the variance the basis explains, per block and per component, the
modality scale, ``n_fit_frames`` (the frames the basis was fit on) and ``drift``.
"""

from __future__ import annotations

import numpy as np

from ..params import PoseParams, WaveletParams
from .features import block_layout
from .pca import HierarchicalPCA, SimilarityBasis
from .pose import PoseReference, PoseTrack

__all__ = ["write_similarity", "write_projections", "read_basis", "write_pose", "read_pose"]


def write_projections(group, y: np.ndarray):
    """Create ``projections (frame, component)`` float32 in ``group`` (replacing any)."""
    n, k = y.shape
    return group.create_array("projections", data=y, chunks=(max(1, min(n, 65536)), k),
                              dimension_names=("frame", "component"), overwrite=True,
                              attributes={"long_name": "weighted coordinates in the "
                                                       "similarity basis"})


def write_similarity(group, res: HierarchicalPCA) -> None:
    """Store a fitted :class:`~vss_core.pca.HierarchicalPCA` in ``group``."""
    write_projections(group, res.projections)
    group.create_array("depth_fill", data=res.depth_fill, dimension_names=("y", "x"),
                       attributes={"units": "mm", "long_name": "depth used for NaN holes"})
    blocks = {}
    for bp in res.blocks:
        key = bp.block.name.replace("/", "-")
        sub = group.create_group(f"blocks/{key}")
        sub.create_array("mean", data=bp.mean, dimension_names=("coefficient",))
        sub.create_array("components", data=bp.components,
                         chunks=(bp.components.shape[0], min(bp.block.size, 1 << 16)),
                         dimension_names=("rank", "coefficient"))
        sub.create_array("variance", data=bp.variance.astype(np.float64),
                         dimension_names=("rank",))
        within = float(bp.variance.sum() / bp.total_variance) if bp.total_variance > 0 else 0.0
        sub.attrs.update({"block": bp.block.name, "modality": bp.block.modality,
                          "level": bp.block.level, "total_variance": bp.total_variance,
                          "explained_within_block": within})
        blocks[bp.block.name] = {"total_variance": bp.total_variance,
                                 "explained_within_block": within,
                                 "variance": [float(v) for v in bp.variance]}
    group.create_array("global_components", data=res.global_components,
                       dimension_names=("score", "component"),
                       attributes={"long_name": "similarity basis over the stacked block scores",
                                   "score_index": [[b, int(j)] for b, j in res.score_index]})
    group.create_array("global_variance", data=res.global_variance, dimension_names=("score",))
    group.create_array("score_mean", data=np.asarray(res.score_mean, dtype=np.float64),
                       dimension_names=("score",),
                       attributes={"long_name": "mean weighted block score of the fit frames"})
    k = res.global_components.shape[1]
    group.attrs.update({
        "n_components": k,
        "component_variance": [float(v) for v in res.global_variance[:k]],
        "global_variance": [float(v) for v in res.global_variance],
        "explained": res.explained,
        "modality_scale": res.modality_scale,
        "blocks": blocks,
        "n_fit_frames": int(len(res.projections)),
        "n_frames_used": int(res.n_used),
        "drift": None,
    })


def read_basis(group, depth_shape, texture_shape, wparams: WaveletParams) -> SimilarityBasis:
    """Load the similarity basis stored in a ``similarity`` group."""
    blocks = block_layout(depth_shape, texture_shape, wparams)
    means, comps = {}, {}
    for b in blocks:
        sub = group[f"blocks/{b.name.replace('/', '-')}"]
        means[b.name] = np.asarray(sub["mean"][:], dtype=np.float32)
        comps[b.name] = np.asarray(sub["components"][:], dtype=np.float32)
    a = group.attrs
    return SimilarityBasis(blocks=blocks, means=means, components=comps,
                           modality_scale=dict(a["modality_scale"]),
                           score_mean=np.asarray(group["score_mean"][:], dtype=np.float64),
                           global_components=np.asarray(group["global_components"][:]),
                           depth_fill=np.asarray(group["depth_fill"][:], dtype=np.float32),
                           unexplained=1.0 - float(a["explained"]))


def write_pose(group, reference, track, params: PoseParams, summary: dict) -> None:
    """Store the head poses (and their reference) in a ``pose`` group.

    Arrays: ``translation (frame, axis)`` mm, ``rotation (frame, angle)`` degrees (yaw,
    pitch, roll), ``residual (frame)`` mm, ``coverage (frame)``, ``valid (frame)``; with
    a reference also ``reference_depth (y, x)`` mm, ``rigid_mask (y, x)`` and
    ``spread (y, x)`` mm.  Attributes: ``enabled`` (frames were stabilised), ``requested``
    (the parameters asked for it), ``centre_mm``, ``pixel_mm``,
    ``noise_mm``, ``sample_frames`` and ``summary`` (what :func:`pose_summary` gives).
    """
    frame = ("frame",)
    group.create_array("translation", data=track.translation.astype(np.float32),
                       dimension_names=("frame", "axis"),
                       attributes={"units": "mm", "axes": ["x", "y", "z"],
                                   "long_name": "head translation from the reference pose"})
    group.create_array("rotation", data=track.rotation.astype(np.float32),
                       dimension_names=("frame", "angle"),
                       attributes={"units": "degree", "angles": ["yaw", "pitch", "roll"],
                                   "long_name": "head rotation from the reference pose"})
    group.create_array("residual", data=track.residual.astype(np.float32), dimension_names=frame,
                       attributes={"units": "mm", "long_name": "robust RMS fit residual"})
    group.create_array("coverage", data=track.coverage.astype(np.float32),
                       dimension_names=frame,
                       attributes={"long_name": "fraction of the rigid points seen"})
    group.create_array("valid", data=track.valid.astype(bool), dimension_names=frame,
                       attributes={"long_name": "the frame has a pose of its own"})
    attrs = {"enabled": reference is not None, "requested": bool(params.enabled),
             "summary": summary}
    if reference is not None:
        yx = ("y", "x")
        group.create_array("reference_depth", data=reference.depth.astype(np.float32),
                           dimension_names=yx, attributes={"units": "mm"})
        group.create_array("rigid_mask", data=reference.rigid.astype(bool), dimension_names=yx)
        group.create_array("spread", data=reference.spread.astype(np.float32),
                           dimension_names=yx, attributes={"units": "mm"})
        attrs |= {"centre_mm": [float(v) for v in reference.centre],
                  "pixel_mm": list(reference.pixel_mm), "noise_mm": float(reference.noise_mm),
                  "sample_frames": [int(f) for f in reference.sample],
                  "motion_ratio": float(reference.motion_ratio)}
    group.attrs.update(attrs)


def read_pose(group):
    """The head poses stored in a ``pose`` group.

    Returns
    -------
    reference : PoseReference or None
        None when stabilisation was off.
    track : PoseTrack
    """
    track = PoseTrack(rotation=np.asarray(group["rotation"][:], dtype=np.float64),
                      translation=np.asarray(group["translation"][:], dtype=np.float64),
                      residual=np.asarray(group["residual"][:]),
                      coverage=np.asarray(group["coverage"][:]),
                      valid=np.asarray(group["valid"][:], dtype=bool))
    a = group.attrs
    if not a.get("enabled", False):
        return None, track
    ref = PoseReference(depth=np.asarray(group["reference_depth"][:]),
                        rigid=np.asarray(group["rigid_mask"][:], dtype=bool),
                        centre=np.asarray(a["centre_mm"], dtype=np.float64),
                        pixel_mm=tuple(a["pixel_mm"]),
                        spread=np.asarray(group["spread"][:]), noise_mm=float(a["noise_mm"]),
                        sample=np.asarray(a["sample_frames"], dtype=np.int64),
                        motion_ratio=float(a.get("motion_ratio", float("nan"))))
    return ref, track
