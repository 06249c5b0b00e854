"""Written English read as a person reads it: numbers, money, times, decimals, ranges,
ordinals, years and decades, units and abbreviations -- and eSpeak NG saying exactly
the words the normaliser wrote (the words, the audio and the phones agree)."""

from __future__ import annotations

import pytest

from vss_core.errors import PronunciationError
from vss_core.speech.text import Lexicon, normalise, words_of

# written -> the words a person says (en-us)
TABLE = [
    ("$5.50", "five dollars and fifty cents"),
    ("$5", "five dollars"),
    ("$1", "one dollar"),
    ("$0.99", "ninety nine cents"),
    ("$1.01", "one dollar and one cent"),
    ("$1,200", "one thousand two hundred dollars"),
    ("$2.5 million", "two point five million dollars"),
    ("£3", "three pounds"),
    ("€20.05", "twenty euros and five cents"),
    ("221B Baker St.", "two twenty one b baker street"),
    ("St. Paul", "saint paul"),
    ("Dr. Smith lives on Mulholland Dr.", "doctor smith lives on mulholland drive"),
    ("Mr. and Mrs. Jones", "mister and missus jones"),
    ("Ms. Lee", "ms lee"),
    ("apples, pears, etc.", "apples pears et cetera"),
    ("e.g. this", "for example this"),
    ("i.e. that", "that is that"),
    ("cats vs. dogs", "cats versus dogs"),
    ("No. 5", "number five"),
    ("I said no.", "i said no"),
    ("1990s", "nineteen nineties"),
    ("the '80s", "the eighties"),
    ("the 1900s", "the nineteen hundreds"),
    ("the 2000s", "the two thousands"),
    ("in 1999", "in nineteen ninety nine"),
    ("since 2005", "since two thousand five"),
    ("in 1905", "in nineteen oh five"),
    ("by 2010", "by twenty ten"),
    ("May 4, 1999", "may four nineteen ninety nine"),
    ("1234 apples", "one thousand two hundred thirty four apples"),
    ("1,000,000", "one million"),
    ("5.50", "five point five zero"),
    ("3.14", "three point one four"),
    ("0.25", "zero point two five"),
    ("-5", "minus five"),
    ("2-3", "two to three"),
    ("10–20 people", "ten to twenty people"),
    ("1990-95", "nineteen ninety to nineteen ninety five"),
    ("21st", "twenty first"),
    ("the 2nd and 3rd", "the second and third"),
    ("100th", "one hundredth"),
    ("3:30", "three thirty"),
    ("3:00", "three o'clock"),
    ("10:05", "ten oh five"),
    ("7pm", "seven p m"),
    ("7:45 a.m.", "seven forty five ay m"),
    ("3.5 kg", "three point five kilograms"),
    ("1 kg", "one kilogram"),
    ("5 km", "five kilometers"),
    ("60 mph", "sixty miles per hour"),
    ("12 ft", "twelve feet"),
    ("500 ml", "five hundred milliliters"),
    ("20 °C", "twenty degrees celsius"),
    ("50%", "fifty percent"),
    ("3.5%", "three point five percent"),
    ("1/2", "one half"),
    ("3/4", "three quarters"),
    ("résumé", "résumé"),
    ("café", "cafe"),
]


@pytest.mark.parametrize("written,said", TABLE)
def test_written_forms_are_read_as_a_person_reads_them(written, said):
    assert " ".join(words_of(normalise(written))) == said


def test_the_table_is_big_enough_and_every_word_has_a_pronunciation():
    assert len(TABLE) >= 40
    lex = Lexicon()
    for _, said in TABLE:
        assert not lex.missing(said.split()), said


def test_an_accent_that_changes_the_word_changes_its_pronunciation():
    lex = Lexicon()
    assert lex.pronunciations("résumé")[0][:3] == ["R", "EH1", "Z"]  # the noun
    assert lex.pronunciations("resume")[0][:3] == ["R", "IH0", "Z"]  # the verb


@pytest.mark.parametrize("text,named", [("5@3", "'@' (in '5@3')"), ("call #5", "'#'")])
def test_an_unspeakable_token_is_named_whole(text, named):
    with pytest.raises(PronunciationError) as err:
        normalise(text, source="--text")
    assert named in str(err.value)


def test_espeak_says_exactly_the_normalised_words_and_its_phones_follow_them():
    """The words, the audio and the phones agree: eSpeak NG is given the normaliser's
    words (never the written forms: its own normaliser has nothing to decide) and each
    of its word events falls on one of them (a pair such as "in the" is one event of
    its dictionary); a word with a fixed pronunciation is spoken with those phones."""
    from vss_core.capture.phones import SILENCE, inventory
    from vss_core.speech.text import ACCENTED
    from vss_core.speech.tts import espeak_spelling
    from vss_core.synthesis.targets import tts_target

    inv = inventory()
    for written, said in TABLE + [("my résumé", ""), ("sleeps in the warm sun", "")]:
        target, speech, words = tts_target(written, Lexicon())
        given = [espeak_spelling(ACCENTED[w][0]) if w in ACCENTED else w for w in words]
        assert [t for t in speech.text.split() if t[:1].isalpha() or t[:2] == "[["] == given
        spans, pos = [], 1
        for tok in speech.text.split():
            spans.append((pos - 1, pos + len(tok)))
            pos += len(tok) + 1
        assert all(any(a <= p <= b for a, b in spans) for _, p in speech.words)
        if said:
            assert " ".join(words) == said
    target, _, _ = tts_target("my résumé", Lexicon())
    phones = [inv.to_arpabet(p) for p in target.phone if p != SILENCE]
    assert phones[-6:] == ["R", "EH", "Z", "AH", "M", "EY"]  # résumé, the noun
