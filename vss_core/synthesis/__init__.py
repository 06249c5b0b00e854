"""Synthesis: a target in, played-back frames out (section 3.5).

Takes a target (phone file with timings, or text) and a corpus version and gives the
frames to play: selected units scaled onto the target timing, nearest frame, no
interpolation; then writes them (EXR frames, manifest, preview video).

Modules: :mod:`~vss_core.synthesis.targets` (reading targets and checking audio),
:mod:`~vss_core.synthesis.planning` (units -> one source frame per output frame),
:mod:`~vss_core.synthesis.timing` (linear timing), :mod:`~vss_core.synthesis.output`
(``vss synthesize``: writing a synthesis folder).
"""
