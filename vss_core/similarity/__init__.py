"""Similarity: frames in, a metric out (the paper's section 3.2).

Takes the corpus frames and gives every frame's coordinates in a low-dimensional
basis and the frame-to-frame transition matrix ``P = exp(-dist / sigma)``.

Modules, in dataflow order: :mod:`~vss_core.similarity.wavelets` (non-standard Haar),
:mod:`~vss_core.similarity.median` (3x3x3 median of the finest level),
:mod:`~vss_core.similarity.features` (per-frame wavelet blocks),
:mod:`~vss_core.similarity.pca` (hierarchical streaming PCA and the global basis),
:mod:`~vss_core.similarity.transitions` (the blockwise F x F matrix),
:mod:`~vss_core.similarity.store` (how the ``similarity`` stage is stored).
"""
