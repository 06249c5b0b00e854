"""A second synthetic capture generator, structurally unlike :mod:`vss_core.rig`: a test
instrument for generalisation (selection is never tuned on it).

Task-dynamic articulation with look-ahead coarticulation instead of dominance
blending, an analytic face of another geometry, gamma durations at a speaking rate that
varies 0.7--1.4x within and across sentences, blinks, brow raises, slow smiles and head
drift, another vocabulary, MFA-style ARPAbet TextGrids with stress digits; the same
capture format and truth columns as the rig.
"""

from .capture import make_session, write_capture_set, write_direct_corpus

__all__ = ["make_session", "write_capture_set", "write_direct_corpus"]
