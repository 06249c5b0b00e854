"""Capture: the capture-session format on disk (input of the pipeline).

Takes a session folder (``session.json``, ``depth/<n>.exr``, ``texture/<n>.exr``,
``phones.TextGrid`` or ``phones.lab``, optional ``audio.wav``) and gives a validated
:class:`~vss_core.capture.session.CaptureSession` whose frames decode on demand, with
its phone intervals mapped onto the internal inventory.

Modules: :mod:`~vss_core.capture.exr` (OpenEXR frames), :mod:`~vss_core.capture.labels`
(TextGrid / HTK label files), :mod:`~vss_core.capture.phones` (the phone inventory and
its ARPAbet / IPA mappings, data in ``data/``), :mod:`~vss_core.capture.session`
(discovery and validation of a session folder).
"""
