"""Speech: audio and text in, phone labels out (section 3.1's labelling, automated).

Takes a recording (WAV of any common rate and channel count) with or without its
transcript, or plain text, and gives :class:`~vss_core.capture.labels.PhoneIntervals`
in the internal inventory: forced alignment of a transcript (pocketsphinx), word
recognition then alignment when there is no transcript (the phone loop as a
fallback), and eSpeak NG speech with its own phone timings for text.  Used by
``vss synthesize`` (targets) and by ingest (sessions with ``audio.wav`` +
``transcript.txt`` and no label file).

Modules: :mod:`~vss_core.speech.audio` (reading, resampling, silent/clipped checks),
:mod:`~vss_core.speech.text` (normalisation, the pronunciation dictionary),
:mod:`~vss_core.speech.spoken` (numbers, money, times, units, abbreviations as words),
:mod:`~vss_core.speech.align` (forced alignment), :mod:`~vss_core.speech.recognise`
(words then alignment; the phone loop), :mod:`~vss_core.speech.tts` (eSpeak NG and
its phone timings), :mod:`~vss_core.speech.festival` (a second voice with exact timings,
for the benchmark and tests), :mod:`~vss_core.speech.intervals` (engine phones ->
covering intervals), :mod:`~vss_core.speech.compare` (phone error rate, onset errors).
"""
