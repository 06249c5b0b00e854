"""Label readers: TextGrid (long and short, as MFA writes it) and HTK .lab."""

import numpy as np
import pytest

from vss_core.capture.labels import (
    PhoneIntervals,
    read_htk_lab,
    read_labels,
    read_textgrid,
    write_htk_lab,
    write_textgrid,
)
from vss_core.errors import LabelError, PhoneSymbolError

TIMINGS = [(0.0, 0.25, "sil"), (0.25, 0.33, "g"), (0.33, 0.41, "ʊ"), (0.41, 0.5, "d"),
           (0.5, 0.8, "sil")]

MFA_SHORT = '''File type = "ooTextFile"
Object class = "TextGrid"

0
0.8
<exists>
2
"IntervalTier"
"words"
0
0.8
2
0
0.25
""
0.25
0.8
"good"
"IntervalTier"
"phones"
0
0.8
5
0
0.25
""
0.25
0.33
"G"
0.33
0.41
"UH1"
0.41
0.5
"D"
0.5
0.8
"sp"
'''


def test_short_textgrid_with_words_tier(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_text(MFA_SHORT)
    iv = read_textgrid(p, "arpabet")
    assert iv.phone == ("sil", "g", "ʊ", "d", "sil")
    assert iv.label == ("", "G", "UH1", "D", "sp")
    np.testing.assert_allclose(iv.start, [0, 0.25, 0.33, 0.41, 0.5])


def test_utf16_textgrid(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_bytes(MFA_SHORT.encode("utf-16"))
    assert read_textgrid(p, "arpabet").phone[1] == "g"


@pytest.mark.parametrize("enc", ["utf-16-le", "utf-16-be"])
def test_utf16_textgrid_without_bom(tmp_path, enc):
    # Windows tools write UTF-16 without a byte-order mark; it was "IndexError"
    p = tmp_path / "phones.TextGrid"
    p.write_bytes(MFA_SHORT.encode(enc))
    assert not p.read_bytes().startswith((b"\xff\xfe", b"\xfe\xff"))
    assert read_textgrid(p, "arpabet").phone == ("sil", "g", "ʊ", "d", "sil")


def test_undecodable_label_file_names_the_encoding(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_bytes(MFA_SHORT.encode("utf-16-le")[:-1] + b"\x00\xd8")  # lone surrogate
    with pytest.raises(LabelError, match=r"phones.TextGrid: not readable as UTF-16-LE text"):
        read_textgrid(p, "arpabet")
    q = tmp_path / "phones.lab"
    q.write_bytes(b"0 100 AA\n\xff\xfe\xfd")
    with pytest.raises(LabelError, match=r"phones.lab: not readable as UTF-8 text.*expected "
                       "UTF-8 or UTF-16"):
        read_htk_lab(q, "arpabet")


def test_speaker_prefixed_tier(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_text(MFA_SHORT.replace('"phones"', '"spk1 - phones"'))
    assert len(read_textgrid(p, "arpabet")) == 5


@pytest.mark.parametrize("phone_set", ["arpabet", "ipa"])
def test_write_read_round_trip(tmp_path, phone_set):
    write_textgrid(tmp_path / "a.TextGrid", TIMINGS, phone_set)
    write_htk_lab(tmp_path / "a.lab", TIMINGS, phone_set)
    for p in ("a.TextGrid", "a.lab"):
        iv = read_labels(tmp_path / p, phone_set)
        assert iv.phone == tuple(t[2] for t in TIMINGS)
        np.testing.assert_allclose(iv.end, [t[1] for t in TIMINGS], atol=1e-7)


def test_htk_units_and_scores(tmp_path):
    p = tmp_path / "x.lab"
    p.write_text("0 2500000 sil -12.5\n2500000 3300000 g\n\n3300000 4100000 UH1 -3.0\n")
    iv = read_htk_lab(p, "arpabet")
    np.testing.assert_allclose(iv.end, [0.25, 0.33, 0.41])


@pytest.mark.parametrize("text,match", [
    ("0 100 sil\n100\n", "line 2: '100' has 1 field"),
    ("0 1e5 sil\n", "not integers"),
    ("0 100 sil\n///\n", "multiple label levels"),
    ("0 100 sil\n100 100 AA1\n", "not after its start"),
    ("0 200 sil\n100 300 AA1\n", "overlaps"),
    ("100 200 sil\n0 100 AA1\n", "out of order"),
])
def test_htk_errors(tmp_path, text, match):
    p = tmp_path / "x.lab"
    p.write_text(text)
    with pytest.raises(LabelError, match=match) as info:
        read_htk_lab(p, "arpabet", session="s9")
    assert "x.lab" in str(info.value) and "'s9'" in str(info.value)


def test_garbage_textgrid(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_text("not a textgrid at all")
    with pytest.raises(LabelError, match="not a readable Praat TextGrid"):
        read_textgrid(p, "arpabet")


def test_textgrid_without_phones_tier(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_text(MFA_SHORT.replace('"phones"', '"syllables"'))
    with pytest.raises(LabelError, match="expected one interval tier named 'phones'"):
        read_textgrid(p, "arpabet")


def test_unknown_symbol_names_interval(tmp_path):
    p = tmp_path / "phones.TextGrid"
    p.write_text(MFA_SHORT.replace('"UH1"', '"UHX"'))
    with pytest.raises(PhoneSymbolError, match=r"interval 3 of tier 'phones'.*'UHX'"):
        read_textgrid(p, "arpabet")


def test_unknown_suffix(tmp_path):
    with pytest.raises(LabelError, match="unknown label format"):
        read_labels(tmp_path / "x.csv", "arpabet")


def _iv(timings):
    return PhoneIntervals(np.array([t[0] for t in timings]), np.array([t[1] for t in timings]),
                          tuple(t[2] for t in timings), tuple(t[2] for t in timings), "t.lab")


def test_frame_phones_gaps_are_silence():
    iv = _iv([(0.1, 0.2, "p"), (0.3, 0.4, "æ")])
    # frames at 0, .05, .1, .15, .2, .25, .3, .35, .4
    assert list(iv.frame_phones(9, 20.0)) == ["sil", "sil", "p", "p", "sil", "sil", "æ", "æ",
                                              "sil"]


def test_check_within():
    iv = _iv([(0.0, 0.4, "sil"), (0.4, 0.44, "p")])
    iv.check_within(10, 25.0)  # session lasts 0.4 s; one frame of slack allowed
    with pytest.raises(LabelError, match="after the session's 9 frames"):
        iv.check_within(9, 25.0)  # 0.36 s + 0.04 slack < 0.44
