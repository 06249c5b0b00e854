"""Corpus: the zarr store of every captured frame, and its published versions.

Takes validated capture sessions and gives the corpus store (``depth``, ``texture``,
frame coordinates and the phone-interval table, appended one session per
transaction) and, beside the frames, the immutable versions a build publishes.

Modules: :mod:`~vss_core.corpus.store` (layout, journalled transactions, lock),
:mod:`~vss_core.corpus.ingest` (parallel decode of sessions into the store),
:mod:`~vss_core.corpus.versions` (atomic version publishing and readers),
:mod:`~vss_core.corpus.frames` (reading frames in playback order, chunk by chunk).
"""
