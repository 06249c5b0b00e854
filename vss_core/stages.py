"""Storage of a version's stages: what the ``similarity`` and ``graph`` groups hold.

``similarity``
    ``projections (frame, component)`` float32; ``depth_fill (y, x)``; per block
    ``blocks/<modality>-<level>/{mean, components, variance}``; the global level
    ``global_components (score, component)``, ``global_variance``, ``score_mean``.
    Attributes: the variance the basis explains, per block and per component, the
    modality scale, ``n_fit_frames`` (the frames the basis was fit on) and ``drift``.
``graph``
    ``units/{phone, cls, session, start, centre, end, interval, centre_pos}`` (unit);
    ``prob``, ``stitch_from``, ``stitch_to`` (from_unit, to_unit); attribute ``counts``.

(``transitions`` is written by :mod:`vss_core.transitions`.)
"""

from __future__ import annotations

import numpy as np

from .features import block_layout
from .graph import UnitGraph
from .params import WaveletParams
from .pca import HierarchicalPCA, SimilarityBasis
from .units import UnitTable

__all__ = ["write_similarity", "write_projections", "read_basis", "write_graph", "read_graph",
           "read_units"]

_UNIT_FIELDS = ("phone", "cls", "session", "start", "centre", "end", "interval", "centre_pos")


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


def write_graph(group, units: UnitTable, gr: UnitGraph) -> None:
    """Store the unit table and the graph in ``group``."""
    u = group.create_group("units")
    for name, values in units.to_dict().items():
        if values.dtype == object:
            arr = u.create_array(name, shape=values.shape, dtype=str, dimension_names=("unit",))
            arr[:] = values
        else:
            u.create_array(name, data=values, dimension_names=("unit",))
    for name in ("prob", "stitch_from", "stitch_to"):
        data = getattr(gr, name)
        group.create_array(name, data=data if name == "prob" else data.astype(np.int32),
                           dimension_names=("from_unit", "to_unit"))
    group.attrs.update({"counts": gr.counts})


def read_units(group) -> UnitTable:
    """The unit table stored in a ``graph`` group."""
    u = group["units"]
    cols = {}
    for name in _UNIT_FIELDS:
        v = u[name][:]
        cols[name] = (np.asarray([str(x) for x in v], dtype=object) if name in ("phone", "cls")
                      else np.asarray(v))
    return UnitTable(**cols)


def read_graph(group) -> UnitGraph:
    """The (pruned) unit graph stored in a ``graph`` group."""
    return UnitGraph(prob=group["prob"][:], stitch_from=group["stitch_from"][:],
                     stitch_to=group["stitch_to"][:], counts=dict(group.attrs["counts"]))
