"""The synthetic capture rig: a test instrument, apart from the production pipeline.

A procedural talking face with known mouth state and head pose per frame: it writes
capture sessions in the session format (or frames straight into a corpus) so the
pipeline can be tested, demonstrated and benchmarked without a real 3D face rig.
Nothing in the production stages imports it.

Modules: :mod:`~vss_core.rig.params` (``RigParams``), :mod:`~vss_core.rig.speech`
(script, phone timings, mouth trajectory, head pose, audio), :mod:`~vss_core.rig.face`
(rendering a frame), :mod:`~vss_core.rig.session` (a whole session),
:mod:`~vss_core.rig.capture` (writers: EXR sessions or direct corpus).
"""
