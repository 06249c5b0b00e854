"""Speech input without a corpus: text normalisation, the pronunciation dictionary, WAV
reading, eSpeak NG's phone timings, forced alignment and phone recognition, and the
comparison of two labellings -- with every bad input the issue names."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.io import wavfile

from vss_core.capture.phones import SILENCE
from vss_core.errors import AlignmentError, AudioError, PronunciationError, VSSError
from vss_core.speech.align import FIRST_RELEASE, AlignerParams, align, decoder_pcm
from vss_core.speech.audio import Audio, read_audio, resample, write_wav
from vss_core.speech.compare import onset_errors, pair_phones, paired_onsets, phone_error_rate
from vss_core.speech.recognise import recognise, recognised_phones
from vss_core.speech.text import Lexicon, normalise
from vss_core.speech.tts import engine_version, exact_onsets, speak, spoken_phones
from vss_core.speech.verify import word_deficits

SENTENCES = ["The quick brown fox jumps over the lazy dog.",
             "Please call Stella and ask her to bring these things with her.",
             "Six spoons of fresh snow peas, five thick slabs of blue cheese."]


@pytest.fixture(scope="module")
def spoken(tmp_path_factory):
    """eSpeak NG speech of SENTENCES as WAV files, with its own phone timings."""
    root = tmp_path_factory.mktemp("speech")
    out = []
    for k, text in enumerate(SENTENCES):
        s = speak(text)
        out.append((text, write_wav(root / f"s{k}.wav", s.samples, s.rate), spoken_phones(s)))
    return out


def test_numbers_ordinals_years_and_accents_become_words():
    assert normalise("I have 2 cats") == ["i", "have", "two", "cats"]
    assert normalise("naïve café") == ["naive", "cafe"]
    assert normalise("On the 21st of May, 1999.") == [
        "on", "the", "twenty", "first", "of", "may", ",", "nineteen", "ninety", "nine", "."]
    assert normalise("3.5% & 1,000") == ["three", "point", "five", "percent", "and", "one",
                                        "thousand"]
    assert normalise("\u201cDon\u2019t\u201d -- stop (now)") == ["don't", "stop", "now"]


@pytest.mark.parametrize("text,named", [("hello @ world", "'@'"), ("call #5", "'#'"),
                                        ("go → there", "'→'"), ("Ωmega", "'Ωmega'"),
                                        (" ... !", "no words to speak")])
def test_a_token_that_cannot_be_spoken_is_an_error_naming_it(text, named):
    with pytest.raises(PronunciationError) as err:
        normalise(text, source="--text")
    assert named in str(err.value) and "--text" in str(err.value)


def test_user_dictionary_comes_before_cmudict_and_missing_words_are_named(tmp_path):
    lex = Lexicon()
    assert lex.missing(["hello", "zorblax", "hello", "vsswug"]) == ["zorblax", "vsswug"]
    with pytest.raises(PronunciationError, match="'zorblax', 'vsswug' are not in CMUdict"):
        lex.require(["zorblax", "vsswug"], "--transcript")
    d = tmp_path / "mine.dict"
    d.write_text("# my words\nZORBLAX Z AO1 R B L AE2 K S\nhello HH EH1 L OW0\n"
                 "hello(2) HH AH0 L OW1\n")
    mine = Lexicon.from_file(d)
    assert mine.pronunciations("zorblax") == [["Z", "AO1", "R", "B", "L", "AE2", "K", "S"]]
    assert mine.pronunciations("Hello") == [["HH", "EH1", "L", "OW0"], ["HH", "AH0", "L", "OW1"]]
    assert mine.pronunciations("world") == Lexicon().pronunciations("world")
    bad = tmp_path / "bad.dict"
    bad.write_text("ok OW1 K EY1\nzorblax Z QQ\n")
    with pytest.raises(PronunciationError, match=r"bad.dict: line 2: phone 'QQ'"):
        Lexicon.from_file(bad)
    with pytest.raises(PronunciationError, match="not found"):
        Lexicon.from_file(tmp_path / "none.dict")


@pytest.mark.parametrize("rate,channels,dtype", [(8000, 1, np.uint8), (44100, 2, np.int16),
                                                 (48000, 1, np.int32), (22050, 2, np.float32),
                                                 (16000, 6, np.int16)])
def test_wav_of_any_common_rate_channels_and_sample_type_is_read(tmp_path, rate, channels,
                                                                 dtype):
    rng = np.random.default_rng(rate + channels)
    x = rng.uniform(-0.5, 0.5, (rate // 2, channels))
    if dtype == np.uint8:
        data = np.round(x * 128 + 128).astype(np.uint8)
        back = (data.astype(np.float64) - 128) / 128
    elif np.dtype(dtype).kind == "i":
        full = 2 ** (8 * np.dtype(dtype).itemsize - 1)
        data = np.round(x * full).astype(dtype)
        back = data.astype(np.float64) / full
    else:
        data = x.astype(dtype)
        back = data.astype(np.float64)
    path = tmp_path / "a.wav"
    wavfile.write(path, rate, data if channels > 1 else data[:, 0])
    a = read_audio(path)
    assert (a.rate, a.channels, len(a.samples)) == (rate, channels, rate // 2)
    np.testing.assert_allclose(a.samples, back.mean(axis=1), atol=1e-6)
    assert a.duration == pytest.approx(0.5)
    y = resample(a.samples, rate, 16000)
    assert len(y) == 8000


def test_plain_pcm_is_read_and_written_as_scipy_io_reads_and_writes_it(tmp_path):
    """The standard-library WAV path (synthesis does not import scipy.io) against
    scipy.io.wavfile: the same samples in, the same samples out; a file whose data is
    shorter than its header says is left to scipy (the same result either way)."""
    from vss_core.speech.audio import _read_plain_pcm

    rng = np.random.default_rng(5)
    for dtype, channels in ((np.int16, 1), (np.int16, 2), (np.uint8, 1), (np.int32, 3)):
        info = np.iinfo(dtype)
        data = rng.integers(info.min, info.max, (4001, channels), endpoint=True).astype(dtype)
        path = tmp_path / f"{np.dtype(dtype).name}-{channels}.wav"
        wavfile.write(path, 22050, data if channels > 1 else data[:, 0])
        rate, got = _read_plain_pcm(path)
        assert rate == 22050 and got.dtype == data.dtype
        np.testing.assert_array_equal(got, data)
    x = rng.integers(-32768, 32767, 3000, endpoint=True).astype(np.int16)
    write_wav(tmp_path / "w.wav", x, 16000)
    rate, back = wavfile.read(tmp_path / "w.wav")
    assert rate == 16000 and back.dtype == np.int16
    np.testing.assert_array_equal(back, x)
    short = tmp_path / "short.wav"
    short.write_bytes((tmp_path / "w.wav").read_bytes()[:-101])  # half a sample cut off
    assert _read_plain_pcm(short) is None
    wavfile.write(tmp_path / "f.wav", 8000, rng.random(100).astype(np.float32))
    assert _read_plain_pcm(tmp_path / "f.wav") is None  # float samples: scipy reads them
    assert read_audio(tmp_path / "f.wav").samples.dtype == np.float32


def test_resampling_keeps_a_tone(tmp_path):
    t = np.arange(44100) / 44100
    y = resample(np.sin(2 * np.pi * 440 * t), 44100, 16000)
    spec = np.abs(np.fft.rfft(y))
    assert np.argmax(spec) * 16000 / len(y) == pytest.approx(440, abs=1.5)


@pytest.mark.parametrize("rates", [(22050, 16000), (44100, 16000), (48000, 16000),
                                   (8000, 16000), (11025, 16000), (16000, 48000)])
@pytest.mark.parametrize("seconds", [0.0003, 0.1, 1.3, 21.0])
def test_resampling_equals_scipy_resample_poly(rates, seconds):
    """The numpy polyphase filter is scipy's (same taps, same alignment), at every
    length: shorter than the filter, a sentence, and past the switch to scipy itself."""
    from scipy.signal import resample_poly

    rate, to = rates
    x = np.random.default_rng(3).standard_normal(max(int(seconds * rate), 1))
    g = np.gcd(rate, to)
    want = resample_poly(x, to // g, rate // g)
    got = resample(x, rate, to)
    assert got.shape == want.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


@pytest.mark.parametrize("case", ["mp3", "text", "flac", "silent", "clipped", "missing",
                                  "truncated"])
def test_bad_audio_is_refused_naming_the_file_and_what_is_accepted(tmp_path, case):
    path = tmp_path / f"{case}.wav"
    if case == "mp3":
        path.write_bytes(b"ID3\x03\x00" + bytes(200))
        expect = "is an MP3 file"
    elif case == "text":
        path.write_text("hello, I am not audio")
        expect = "is not a WAV file"
    elif case == "flac":
        path.write_bytes(b"fLaC" + bytes(200))
        expect = "is a FLAC file"
    elif case == "silent":
        write_wav(path, np.zeros(16000, np.int16), 16000)
        expect = "silent"
    elif case == "clipped":
        x = np.clip(3 * np.sin(np.arange(16000) / 5.0), -1, 1)
        write_wav(path, x, 16000)
        expect = "clipped"
    elif case == "missing":
        expect = "not found"
    else:
        write_wav(path, np.ones(1000, np.int16), 16000)
        path.write_bytes(path.read_bytes()[:30])
        expect = "not a readable PCM WAV"
    with pytest.raises(AudioError) as err:
        align(path, "hello world")
    msg = str(err.value)
    assert str(path) in msg and expect in msg, msg
    if case in ("mp3", "text", "flac", "missing"):
        assert "WAV files (RIFF, RIFX or RF64)" in msg
    assert isinstance(err.value, VSSError) and isinstance(err.value, ValueError)


def test_espeak_reports_phone_timings_covering_its_audio(spoken):
    assert engine_version().startswith("eSpeak NG ")
    s = speak("Take two cups.")
    burst, closure = spoken_phones(s, stop_onset="burst"), spoken_phones(s)
    assert burst.phone == closure.phone
    assert burst.start[0] == 0 and burst.last_end == pytest.approx(s.duration)
    assert np.all(burst.end > burst.start) and np.all(burst.start[1:] == burst.end[:-1])
    assert [p for p in burst.phone if p != SILENCE] == ["t", "eɪ", "k", "t", "uː", "k", "ʌ",
                                                        "p", "s"]
    # a stop's closure is exact digital silence before its burst: "closure" starts it there
    stops = [k for k, p in enumerate(closure.phone) if p in ("t", "k", "p")]
    moved = [k for k in stops if closure.start[k] < burst.start[k] - 0.009]
    assert moved, "no stop had a silent closure"
    for k in moved:
        lo, hi = (np.array([closure.start[k], burst.start[k]]) * s.rate).round().astype(int)
        assert not np.any(s.samples[lo:hi]), "the closure is not silent"


def test_alignment_of_generated_speech_lands_near_the_known_timings(spoken):
    errs = []
    for text, wav, ref in spoken:
        res = align(wav, text)
        assert [w for _, _, w in res.words] == [t for t in normalise(text)
                                                 if t.isalpha() or "'" in t]
        assert res.phones.start[0] == 0 and res.phones.last_end == pytest.approx(
            read_audio(wav).duration)
        assert phone_error_rate(ref, res.phones) < 0.15
        errs.append(onset_errors(ref, res.phones))
        assert res.aligner.startswith("pocketsphinx 5")
    errs = np.concatenate(errs)
    assert len(errs) > 90
    assert np.median(errs) <= 0.015
    assert np.mean(errs <= 0.05) >= 0.9


def test_alignment_beats_the_first_release_settings_on_the_same_speech(spoken):
    """5 ms frames, dither and 100 ms pauses against 10 ms frames, no dither and free
    silences (measured at scale by bench/bench_speech.py): closer to the known onsets,
    and >= 90 % within 20 ms of the onsets eSpeak NG synthesises exactly."""
    now, first, exact = [], [], []
    for text, wav, ref in spoken:
        s = speak(text)
        idx, d = paired_onsets(ref, align(wav, text).phones)
        now.append(d)
        exact.append(d[exact_onsets(s)[idx]])
        first.append(paired_onsets(ref, align(wav, text, params=FIRST_RELEASE).phones)[1])
    now, first, exact = (np.abs(np.concatenate(v)) for v in (now, first, exact))
    assert np.mean(now <= 0.02) > np.mean(first <= 0.02) + 0.05
    assert np.median(now) < np.median(first)
    assert len(exact) > 80 and np.mean(exact <= 0.02) >= 0.9


def test_alignment_is_a_function_of_the_audio_alone(spoken):
    text, wav, _ = spoken[0]
    one = align(wav, text)
    align(spoken[1][1], spoken[1][0])  # the reused decoder has seen other audio since
    two = align(wav, text)
    assert one.phones.phone == two.phones.phone
    np.testing.assert_array_equal(one.phones.start, two.phones.start)
    assert one.word_fit == two.word_fit and len(one.word_fit) == len(one.words)
    a = read_audio(wav)
    pcm, pad = decoder_pcm(a, dither=True)
    assert pcm == decoder_pcm(a, dither=True)[0]
    x = np.frombuffer(pcm, np.int16)
    assert pad == 60 and np.all(np.abs(x[:4800]) <= 1) and np.mean(x[:4800] == 0) < 0.5
    assert np.array_equal(np.frombuffer(decoder_pcm(a)[0], np.int16)[:4800], np.zeros(4800))


def test_aligner_params_are_validated():
    assert AlignerParams().to_dict() == {"frame_s": 0.005, "min_pause_s": 0.1, "dither": True,
                                         "verify": True, "max_word_deficit": 56.0,
                                         "min_mean_fit": -82.0, "min_pause_fit": -44.0}
    assert FIRST_RELEASE.frate == 100 and not FIRST_RELEASE.verify
    with pytest.raises(ValueError, match=r"AlignerParams.frame_s is 0.5; expected"):
        AlignerParams(frame_s=0.5)
    with pytest.raises(ValueError, match=r"AlignerParams.verify is 1; expected True or False"):
        AlignerParams(verify=1)


def test_a_wrong_word_is_refused_naming_it_and_the_right_ones_are_not(spoken):
    text, wav, _ = spoken[0]
    good = align(wav, text)
    assert word_deficits(good.word_fit).min() > -AlignerParams().max_word_deficit
    with pytest.raises(AlignmentError) as err:
        align(wav, "The slow brown fox jumps over the lazy dog.", source="script.txt")
    msg = str(err.value)
    assert "the word 'slow' (by " in msg and "script.txt" in msg and str(wav) in msg
    assert "--audio alone" in msg
    # the first release accepted it
    align(wav, "The slow brown fox jumps over the lazy dog.", params=FIRST_RELEASE)


def test_word_deficit_is_each_word_against_the_mean_of_the_others():
    fit = np.array([-20.0, -30.0, -100.0, -10.0])
    np.testing.assert_allclose(word_deficits(fit), [fit[k] - np.delete(fit, k).mean()
                                                    for k in range(4)])
    assert word_deficits(np.array([-5.0])).tolist() == [0.0]


def test_exact_onsets_leave_out_what_espeak_does_not_time_exactly():
    s = speak("Yellow oil, all morning, many linen rooms.")
    iv, ex = spoken_phones(s), exact_onsets(s)
    assert len(ex) == len(iv.phone) and not any(ex[k] for k, p in enumerate(iv.phone)
                                                if p == SILENCE)
    prev = [SILENCE] + list(iv.phone[:-1])
    vowels = {"e", "əʊ", "ɔɪ", "ɔː", "ɪ", "iː", "uː", "ʌ", "æ"}
    for k, (p, q) in enumerate(zip(prev, iv.phone)):
        if q in vowels and p in {"l", "r", "w", "j", "m", "n", "ŋ"}:
            assert not ex[k], (k, p, q)  # a vowel after a liquid or nasal
        if q in {"l", "r", "w", "j"} and p in vowels:
            assert not ex[k], (k, p, q)  # a liquid after a vowel
    assert ex[list(iv.phone).index("j")] and ex[list(iv.phone).index("m")]
    # "morning": eSpeak's O@ is split into ɔː + r halves; the r half is a guess
    k = [i for i, (p, q) in enumerate(zip(iv.phone, iv.phone[1:])) if (p, q) == ("ɔː", "r")]
    assert k and not ex[k[0] + 1]


def test_paired_onsets_are_the_signed_onset_errors_with_their_reference_index(spoken):
    text, wav, ref = spoken[1]
    hyp = align(wav, text).phones
    idx, d = paired_onsets(ref, hyp)
    np.testing.assert_allclose(np.abs(d), onset_errors(ref, hyp))
    assert all(ref.phone[k] != SILENCE for k in idx) and np.all(np.diff(idx) > 0)


def test_audio_at_another_rate_and_stereo_aligns_the_same(spoken, tmp_path):
    text, wav, ref = spoken[0]
    a = read_audio(wav)
    x = resample(a.samples, a.rate, 44100)
    stereo = tmp_path / "stereo44k.wav"
    wavfile.write(stereo, 44100, np.stack([x, x], axis=1).astype(np.float32))
    one, two = align(a, text), align(stereo, text)
    assert one.phones.phone == two.phones.phone
    assert np.max(np.abs(one.phones.start - two.phones.start)) <= 0.02


@pytest.mark.parametrize("transcript", ["she sells sea shells by the sea shore",
                                        "hello world",
                                        "one two three four five six seven eight nine ten "
                                        "eleven twelve thirteen fourteen"])
def test_a_transcript_that_does_not_match_is_refused_suggesting_audio_alone(spoken, transcript):
    _, wav, _ = spoken[0]
    with pytest.raises(AlignmentError) as err:
        align(wav, transcript, source="script.txt")
    msg = str(err.value)
    assert "does not match" in msg and str(wav) in msg and "script.txt" in msg
    assert "--audio alone" in msg


def test_audio_shorter_than_the_transcript_and_bad_transcripts_are_refused(spoken):
    _, wav, _ = spoken[0]
    with pytest.raises(AudioError, match="shorter than the transcript"):
        align(wav, " ".join(["antidisestablishmentarianism"] * 12))
    with pytest.raises(PronunciationError, match="no words to speak"):
        align(wav, "?! ... ,")
    with pytest.raises(PronunciationError, match="'zorblax' is not in CMUdict"):
        align(wav, "the zorblax jumps")


def test_recognised_phones_cover_the_audio_and_are_near_the_truth(spoken):
    pers = []
    for text, wav, ref in spoken:
        rec = recognised_phones(wav)
        assert rec.start[0] == 0 and rec.last_end == pytest.approx(read_audio(wav).duration)
        assert np.all(rec.end > rec.start) and np.all(rec.start[1:] == rec.end[:-1])
        assert "recognised" in rec.source
        pers.append(phone_error_rate(ref, rec))
        assert phone_error_rate(ref, align(wav, text).phones) < pers[-1]
    assert np.mean(pers) < 0.8  # far from perfect (the benchmark says how far), not noise
    silent = Audio(samples=np.zeros(16000, np.float32), rate=16000, channels=1, path="z.wav")
    with pytest.raises(AudioError, match="z.wav: the audio is silent"):
        recognise(silent)


def _levenshtein(a, b):
    if not a or not b:
        return len(a) + len(b)
    return min(_levenshtein(a[1:], b) + 1, _levenshtein(a, b[1:]) + 1,
               _levenshtein(a[1:], b[1:]) + (a[0] != b[0]))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from("abc"), max_size=6), st.lists(st.sampled_from("abc"),
                                                                max_size=6))
def test_phone_pairing_is_a_minimum_edit_distance_alignment(a, b):
    pairs, dist = pair_phones(a, b)
    assert dist == _levenshtein(a, b)
    assert all(i1 < i2 and j1 < j2 for (i1, j1), (i2, j2) in itertools.pairwise(pairs))
    subs = sum(a[i] != b[j] for i, j in pairs)
    assert dist == subs + (len(a) - len(pairs)) + (len(b) - len(pairs))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.5, 3.0), st.floats(0.0, 0.6),
                          st.sampled_from([SILENCE, "t", "æ"])), max_size=12),
       st.floats(0.2, 2.5))
def test_intervals_cover_exactly_the_audio_whatever_the_engine_rows(raw, duration):
    # engines report rows that overlap, leave gaps, and run past the end of the audio
    # (a decoder's trailing silence frames): the intervals still end at the audio's end
    from vss_core.speech.intervals import cover

    rows = []
    for start, length, sym in sorted(raw):
        rows.append((start, start + length, sym, sym.upper()))
    iv = cover(rows, duration, "engine")
    assert iv.start[0] == 0.0 and iv.end[-1] == pytest.approx(duration, abs=1e-12)
    assert np.all(iv.end > iv.start) and np.array_equal(iv.start[1:], iv.end[:-1])
    assert iv.end.max() <= duration
    silent = [p == SILENCE for p in iv.phone]
    assert not any(a and b for a, b in zip(silent, silent[1:]))  # silences merged


# -- text -> speech: eSpeak NG's own phone timings ------------------------------------------


def _events_ms(speech):
    """eSpeak NG's phoneme events read straight from the Speech: (sample, name) pairs."""
    return [(round(t * speech.rate), n) for t, n in speech.phonemes]


@pytest.mark.parametrize("text", ["I have 2 cats.", "Please call Stella, and bring the map."])
def test_a_text_target_is_espeaks_own_phoneme_events_to_the_sample(text):
    from vss_core.speech.tts import ESPEAK_TO_ARPABET
    from vss_core.synthesis.targets import tts_target

    target, speech, words = tts_target(text, Lexicon())
    assert words == [t for t in normalise(text) if t[:1].isalpha()]
    assert target.phone == spoken_phones(speech).phone
    np.testing.assert_array_equal(target.start, spoken_phones(speech).start)
    # independent of spoken_phones: every speech phone starts at the sample of an event,
    # or (a stop) where the exact digital silence before that event's burst begins
    events = _events_ms(speech)
    at = {s for s, _ in events}
    for t, p in zip(target.start, target.phone):
        if p == SILENCE:
            continue
        n = round(t * speech.rate)
        assert abs(t * speech.rate - n) < 1e-6, "a target onset between two samples"
        if n in at:
            continue
        later = [s for s, name in events if s > n and ESPEAK_TO_ARPABET.get(name, "")
                 .split()[:1] and ESPEAK_TO_ARPABET[name].split()[0] in
                 ("P", "B", "T", "D", "K", "G", "CH", "JH")]
        split = [s for s, name in events if len(ESPEAK_TO_ARPABET.get(name, "").split()) == 2]
        assert later or split, (p, t)
        if later and not np.any(speech.samples[n:later[0]]):
            continue  # a stop's closure: silent from here to its burst
        assert split, (p, t)  # the second half of a two-phone eSpeak phoneme


def test_a_user_dictionary_word_is_spoken_with_its_pronunciation(tmp_path):
    from vss_core.capture.phones import inventory
    from vss_core.synthesis.targets import tts_target

    d = tmp_path / "mine.dict"
    d.write_text("zorblax Z AO1 R B L AE2 K S\n")
    target, _, _ = tts_target("the zorblax", Lexicon.from_file(d))
    inv = inventory()
    said = [inv.to_arpabet(p) for p in target.phone if p != SILENCE]
    assert said[-8:] == ["Z", "AO", "R", "B", "L", "AE", "K", "S"]
    with pytest.raises(PronunciationError, match="'zorblax' is not in CMUdict"):
        tts_target("the zorblax", Lexicon())


def test_arpabet_spelled_for_espeak_comes_back_as_the_same_phones():
    """Round trip through eSpeak NG's own phoneme reader, for CMUdict's pronunciations of
    a spread of words (an independent reference: CMUdict)."""
    from vss_core.speech.tts import ESPEAK_TO_ARPABET, espeak_spelling

    lex = Lexicon()
    words = ["nutshell", "anchovy", "butter", "about", "bird", "pleasure", "judge", "thing",
             "this", "yellow", "choice", "house", "boy", "could", "father", "caught",
             "measure", "singing", "ahead", "fire", "hour", "world", "zebra", "ouch"]
    for w in words:
        pron = lex.pronunciations(w)[0]
        s = speak(espeak_spelling(pron))
        got = " ".join(ESPEAK_TO_ARPABET[n] for _, n in s.phonemes).split()
        assert got == [p.rstrip("012") for p in pron], (w, espeak_spelling(pron))


def test_every_phoneme_espeak_says_for_many_words_has_a_corpus_phone():
    """eSpeak NG's own pronunciations (its dictionary and rules) of 1500 CMUdict words:
    each phoneme maps, and the mapped phones agree with CMUdict's for most phones."""
    from vss_core.speech.text import _cmu_bytes

    lines = _cmu_bytes().decode().splitlines()
    rng = np.random.default_rng(0)
    picked = [lines[k] for k in rng.choice(len(lines), 1500, replace=False)]
    words = [ln.split()[0] for ln in picked if "(" not in ln.split()[0]
             and ln.split()[0].isalpha()]
    refs = [[p.rstrip("012") for p in ln.split("#")[0].split()[1:]] for ln in picked
            if "(" not in ln.split()[0] and ln.split()[0].isalpha()]
    from vss_core.capture.phones import inventory
    inv = inventory()
    errors = total = 0
    for k in range(0, len(words), 60):
        chunk = words[k:k + 60]
        s = speak(" , ".join(chunk))
        got = [inv.to_arpabet(p) for p in spoken_phones(s).phone if p != SILENCE]
        ref = [inventory().to_internal(a, "arpabet") for r in refs[k:k + 60] for a in r]
        ref = [inv.to_arpabet(p) for p in ref]
        from vss_core.capture.labels import PhoneIntervals
        a = PhoneIntervals(start=np.arange(len(ref)), end=np.arange(len(ref)) + 1.0,
                           phone=tuple(inv.to_internal(x, "arpabet") for x in ref),
                           label=tuple(ref))
        b = PhoneIntervals(start=np.arange(len(got)), end=np.arange(len(got)) + 1.0,
                           phone=tuple(inv.to_internal(x, "arpabet") for x in got),
                           label=tuple(got))
        errors += phone_error_rate(a, b) * len(ref)
        total += len(ref)
    assert errors / total < 0.25


def test_a_phoneme_with_no_corpus_phone_is_an_error_naming_it_and_its_word():
    from vss_core.errors import TTSError
    from vss_core.speech.tts import Speech

    s = speak("the cat")
    odd = Speech(samples=s.samples, rate=s.rate,
                 phonemes=s.phonemes[:3] + ((s.phonemes[3][0], "x!"),) + s.phonemes[4:],
                 words=s.words, voice=s.voice, engine=s.engine, text=s.text)
    with pytest.raises(TTSError, match=r"phoneme 'x!' \(in 'cat'\) .* no phone of the corpus"):
        spoken_phones(odd)


# -- a second, independent voice: Festival kal_diphone ----------------------------------------

FESTIVAL_SAID = ["please call stella and ask her to bring these things with her from the store",
                 "the birch canoe slid on the smooth planks"]


@pytest.fixture(scope="module")
def festival():
    from vss_core.speech.festival import festival_speak

    return festival_speak(FESTIVAL_SAID)


def _as_audio(v):
    return Audio(samples=v.samples.astype(np.float32) / 32768, rate=v.rate, channels=1,
                 path=f"<festival: {v.text[:20]}>")


def test_festival_speech_comes_with_its_segment_times_in_the_inventory(festival):
    from vss_core.capture.phones import inventory

    inv = inventory()
    v = festival[1]
    assert v.rate == 16000 and v.engine == "Festival (kal_diphone)"
    assert v.phones.start[0] == 0 and v.phones.last_end == pytest.approx(v.duration)
    said = [inv.to_arpabet(p) for p in v.phones.phone if p != SILENCE]
    lex = Lexicon()
    # Festival's own lexicon (CMU) and CMUdict agree on these words
    assert said == [p.rstrip("012") for w in v.text.split() for p in lex.pronunciations(w)[0]]


def test_alignment_of_a_voice_nobody_tuned_on_lands_near_its_own_times(festival):
    errs = np.concatenate([onset_errors(v.phones, align(_as_audio(v), v.text).phones)
                           for v in festival])
    assert len(errs) > 60
    assert np.median(errs) <= 0.02 and np.mean(errs <= 0.04) >= 0.85


def test_audio_alone_is_recognised_through_words_then_aligned(festival):
    from vss_core.speech.recognise import recognise_words

    pers, wrong, said = [], 0, 0
    for v in festival:
        rec = recognise_words(_as_audio(v))
        assert rec.method == "words" and rec.words and rec.note == ""
        truth = v.text.split()
        wrong, said = wrong + pair_phones(truth, list(rec.words))[1], said + len(truth)
        assert "words recognised" in rec.phones.source
        assert rec.provenance()["recognised_words"] == list(rec.words)
        pers.append(phone_error_rate(v.phones, rec.phones))
        assert pers[-1] < phone_error_rate(v.phones, recognise(_as_audio(v)))  # beats the loop
    assert np.mean(pers) <= 0.3 and wrong / said <= 0.4


def test_recognition_falls_back_to_the_phone_loop_and_says_why(festival, monkeypatch):
    import vss_core.speech.recognise as R

    monkeypatch.setattr(R, "decode_words", lambda audio: ([], {}))
    rec = R.recognise_words(_as_audio(festival[1]))
    assert rec.method == "phone loop" and rec.words == () and "no words" in rec.note
    assert rec.provenance()["recognition"] == "phone loop"
    monkeypatch.setattr(R, "decode_words", lambda audio: (["establishment"] * 30, {}))
    rec = R.recognise_words(_as_audio(festival[1]))
    assert rec.method == "phone loop" and "did not align" in rec.note


def test_another_recordings_transcript_and_a_missing_word_are_refused_saying_why(spoken):
    quick = spoken[0][1]
    with pytest.raises(AlignmentError, match=r"mean fit -\d+, at least -82 is accepted\): is "
                                             r"it the transcript of another recording"):
        align(quick, "Glue the sheet to the dark blue background now.")
    with pytest.raises(AlignmentError, match=r"the pause at [\d.]+ s \(\d+ ms\) sounds like "
                                             r"speech .*a word is missing"):
        align(quick, "The quick brown fox jumps over the lazy.")
    # the settings without the word test accept it, as the first release did
    align(quick, "The quick brown fox jumps over the lazy.", params=AlignerParams(verify=False))
