"""Written forms to the words a person says: numbers, money, times, units, abbreviations.

:func:`spell_out` rewrites the tokens of written English that are not plain words
into words, before :func:`vss_core.speech.text.normalise` splits the text::

    written         said
    1234 apples     one thousand two hundred thirty four apples (a cardinal)
    in 1999         nineteen ninety nine (a year after in/since/by/of/from/until/ a
                    month..., or before BC/AD; otherwise a cardinal)
    1990s, '80s     nineteen nineties, eighties
    21st            twenty first
    5.50, 0.25      five point five zero, zero point two five (every digit read)
    2-3, 1990–95    two to three (a range of numbers)
    -5              minus five
    $5.50, £1       five dollars and fifty cents, one pound
    $2.5 million    two point five million dollars
    3:30, 7pm       three thirty, seven p m (3:00 is three o'clock, 3:05 three oh five)
    3.5 kg, 60 mph  three point five kilograms, sixty miles per hour
    50%, 1/2        fifty percent, one half
    221B            two twenty one b (a house number: the hundreds, then the rest)
    Dr. Smith,      doctor smith; mulholland drive (after a capitalised word the
    Mulholland Dr.  street sense: St., Dr.)
    e.g., etc.      for example, et cetera; No. 5 number five

Numbers are read in American English (no "and" inside a number: the voice is en-us).
"""

from __future__ import annotations

import re

__all__ = ["spell_out", "number_words", "UNITS", "ABBREVIATIONS"]

_ONES = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine"]

# unit -> (singular, plural); only after a number
UNITS = {
    "kg": ("kilogram", "kilograms"), "g": ("gram", "grams"), "mg": ("milligram", "milligrams"),
    "km": ("kilometer", "kilometers"), "m": ("meter", "meters"), "cm": ("centimeter",
                                                                         "centimeters"),
    "mm": ("millimeter", "millimeters"), "mi": ("mile", "miles"), "ft": ("foot", "feet"),
    "lb": ("pound", "pounds"), "lbs": ("pound", "pounds"), "oz": ("ounce", "ounces"),
    "ml": ("milliliter", "milliliters"), "mph": ("mile per hour", "miles per hour"),
    "km/h": ("kilometer per hour", "kilometers per hour"),
    "kph": ("kilometer per hour", "kilometers per hour"),
    "min": ("minute", "minutes"), "mins": ("minute", "minutes"), "hr": ("hour", "hours"),
    "hrs": ("hour", "hours"), "ms": ("millisecond", "milliseconds"), "hz": ("hertz", "hertz"),
    "khz": ("kilo hertz", "kilo hertz"), "kb": ("kilobyte", "kilobytes"),
    "mb": ("megabyte", "megabytes"), "gb": ("gigabyte", "gigabytes"),
    "tb": ("terabyte", "terabytes"), "°c": ("degree celsius", "degrees celsius"),
    "°f": ("degree fahrenheit", "degrees fahrenheit"), "°": ("degree", "degrees"),
}
_CURRENCY = {"$": ("dollar", "dollars", "cent", "cents"), "£": ("pound", "pounds", "penny",
                                                                "pence"),
             "€": ("euro", "euros", "cent", "cents"), "¥": ("yen", "yen", "", "")}
# abbreviation (lower case, with its dots) -> words; (before a name, after a name)
ABBREVIATIONS = {
    "mr.": "mister", "mrs.": "missus", "ms.": "ms", "prof.": "professor", "jr.": "junior",
    "sr.": "senior", "ave.": "avenue", "rd.": "road", "blvd.": "boulevard", "mt.": "mount",
    "ft.": "fort", "etc.": "et cetera", "e.g.": "for example", "i.e.": "that is",
    "vs.": "versus", "approx.": "approximately", "co.": "company", "inc.": "incorporated",
    "ltd.": "limited", "dept.": "department", "jan.": "january", "feb.": "february",
    "aug.": "august", "sept.": "september", "oct.": "october", "nov.": "november",
    "dec.": "december", "a.m.": "ay m", "p.m.": "p m", "u.s.": "u s", "u.k.": "u k",
    "st.": ("saint", "street"), "dr.": ("doctor", "drive"),
}
_YEAR_CUES = {"in", "since", "by", "of", "from", "until", "till", "year", "circa", "before",
              "after", "during", "around", "january", "february", "march", "april", "may",
              "june", "july", "august", "september", "october", "november", "december",
              "spring", "summer", "autumn", "fall", "winter"}
_DECADES = {"2": "twenties", "3": "thirties", "4": "forties", "5": "fifties", "6": "sixties",
            "7": "seventies", "8": "eighties", "9": "nineties"}
_FRACTIONS = {(1, 2): "one half", (1, 4): "one quarter", (3, 4): "three quarters",
              (1, 3): "one third", (2, 3): "two thirds"}
_NUM = r"\d{1,3}(?:,\d{3})+|\d+"


def _clean(text: str) -> str:
    return " ".join(w for w in re.split(r"[\s\-,]+", text.lower()) if w and w != "and")


def number_words(num: str, *, year: bool = False, ordinal: bool = False) -> str:
    """A written number in words (``"1,234"`` -> ``"one thousand two hundred thirty four"``).

    Parameters
    ----------
    num : str
        Digits, optionally with thousands separators, a decimal part and a sign.
    year : bool
        Read 1100..2099 as a year ("nineteen ninety nine", "two thousand five").
    ordinal : bool
        "twenty first".
    """
    from num2words import num2words

    neg = num.startswith("-")
    plain = num.lstrip("-").replace(",", "")
    whole, _, frac = plain.partition(".")
    if ordinal:
        out = num2words(int(whole), to="ordinal")
    elif year and not frac and re.fullmatch(r"1[1-9]\d\d|20\d\d", whole):
        out = num2words(int(whole), to="year")
    else:
        out = num2words(int(whole or "0"))
        if frac:
            out += " point " + " ".join(_ONES[int(d)] for d in frac)
    return ("minus " if neg else "") + _clean(out)


def _decade(m: re.Match) -> str:
    digits = m.group("dec")
    if len(digits) == 2:
        return _DECADES.get(digits[0], number_words(digits) + "s")
    if digits.endswith("00"):
        head = number_words(digits, year=True)
        return head[:-len("hundred")] + "hundreds" if head.endswith("hundred") else \
            head[:-len("thousand")] + "thousands"
    head, tens = number_words(digits[:2]), digits[2]
    if tens == "0":  # 1900s handled above; 1905s is odd: "nineteen oh fives"
        return f"{head} oh {number_words(digits[3])}s"
    return f"{head} {_DECADES.get(tens, 'tens')}" if digits[3] == "0" else \
        number_words(digits, year=True) + "s"


def _money(m: re.Match) -> str:
    one, many, sub_one, sub_many = _CURRENCY[m.group("cur")]
    amount, scale = m.group("amt"), m.group("scale")
    if scale:
        return f"{number_words(amount)} {scale.lower()} {many}"
    whole, _, cents = amount.replace(",", "").partition(".")
    w = int(whole)
    parts = []
    if w or not cents:
        parts.append(f"{number_words(whole)} {one if w == 1 else many}")
    if cents and sub_one:
        c = int((cents + "0")[:2])
        if c:
            parts.append(f"{number_words(str(c))} {sub_one if c == 1 else sub_many}")
    elif cents:
        return f"{number_words(amount)} {many}"
    return " and ".join(parts)


def _time(m: re.Match) -> str:
    h, mm, ampm = int(m.group("h")), m.group("m"), m.group("ampm")
    out = number_words(str(h))
    if mm == "00":
        out += "" if ampm else " o'clock"
    elif mm.startswith("0"):
        out += " oh " + _ONES[int(mm[1])]
    else:
        out += " " + number_words(mm)
    if ampm:
        out += " ay m" if ampm.lower().startswith("a") else " p m"
    return out


def _unit(m: re.Match) -> str:
    num, unit = m.group("num"), m.group("unit").lower()
    one, many = UNITS[unit]
    return f"{number_words(num)} {one if num in ('1', '-1') else many}"


def _house(m: re.Match) -> str:
    digits, letter = m.group("digits"), m.group("letter").lower()
    name = "ay" if letter == "a" else letter
    if len(digits) == 3 and digits[1] != "0":
        return f"{number_words(digits[0])} {number_words(digits[1:])} {name}"
    return f"{number_words(digits)} {name}"


def _abbreviation(m: re.Match, text: str) -> str:
    word = ABBREVIATIONS[m.group("abbr").lower()]
    if isinstance(word, tuple):  # St., Dr.: saint/doctor before a name, street/drive after
        before = text[:m.start()].rstrip().split()
        after_name = bool(before) and before[-1][:1].isupper() and before[-1].isalpha()
        word = word[1] if after_name else word[0]
    # the dot of an abbreviation that ends the text also ends its sentence
    return word + (" ." if not text[m.end():].strip() else "")


def _cardinal(m: re.Match, text: str) -> str:
    num = m.group("n")
    before = re.findall(r"[^\W\d_]+", text[max(0, m.start() - 40):m.start()].lower())
    after = text[m.end():].lstrip()
    year = (bool(before) and before[-1] in _YEAR_CUES) or bool(
        re.match(r"(BC|AD|BCE|CE)\b", after))
    return number_words(num, year=year and "," not in num)


_ABBR = re.compile(r"(?<![\w.])(?P<abbr>" + "|".join(
    re.escape(a) for a in sorted(ABBREVIATIONS, key=len, reverse=True)) + r")(?!\w)",
    re.IGNORECASE)
_NUMERO = re.compile(r"(?<![\w.])no\.\s?(?=\d)", re.IGNORECASE)
_MONEY = re.compile(r"(?P<cur>[$£€¥])\s?(?P<amt>(?:" + _NUM + r")(?:\.\d+)?)"
                    r"(?:\s?(?P<scale>thousand|million|billion|trillion)\b)?", re.IGNORECASE)
_TIME = re.compile(r"(?<![\d:])(?P<h>[01]?\d|2[0-3]):(?P<m>[0-5]\d)(?![\d:])"
                   r"(?:\s?(?P<ampm>[ap]\.?m\.?)(?![a-z]))?", re.IGNORECASE)
_HOUR = re.compile(r"(?<![\d.:])(?P<h>1[0-2]|[1-9])\s?(?P<ampm>[ap]\.?m\.?)(?![a-z])",
                   re.IGNORECASE)
_RANGE = re.compile(r"(?<![\w.,-])(?P<a>(?:" + _NUM + r")(?:\.\d+)?)\s?[-–]\s?"
                    r"(?P<b>(?:" + _NUM + r")(?:\.\d+)?)(?![\d.])")
_DECADE = re.compile(r"(?<![\w.])'?(?P<dec>\d\d(?:\d\d)?)'?s\b")
_ORDINAL = re.compile(r"(?<![\w.])(?P<n>" + _NUM + r")(?P<suf>st|nd|rd|th)\b", re.IGNORECASE)
_UNIT = re.compile(r"(?<![\w.])(?P<num>-?(?:" + _NUM + r")(?:\.\d+)?)\s?(?P<unit>" + "|".join(
    re.escape(u) for u in sorted(UNITS, key=len, reverse=True)) + r")(?![\w/])",
    re.IGNORECASE)
_PERCENT = re.compile(r"(?<![\w.])(?P<num>-?(?:" + _NUM + r")(?:\.\d+)?)\s?%")
_FRACTION = re.compile(r"(?<![\w./])(?P<a>\d)/(?P<b>\d)(?![\w/])")
_HOUSE = re.compile(r"(?<![\w.])(?P<digits>\d{1,4})(?P<letter>[A-Za-z])\b")
_NUMBER = re.compile(r"(?<![\w.])(?P<n>-?(?:" + _NUM + r")(?:\.\d+)?)(?![\w])")


def _range(m: re.Match, text: str) -> str:
    a, b = m.group("a"), m.group("b")
    years = all(re.fullmatch(r"1[1-9]\d\d|20\d\d", x) for x in (a, b))
    if re.fullmatch(r"(1[1-9]|20)\d\d", a) and re.fullmatch(r"\d\d", b):  # 1990-95
        return f"{number_words(a, year=True)} to {number_words(a[:2] + b, year=True)}"
    return f"{number_words(a, year=years)} to {number_words(b, year=years)}"


def _fraction(m: re.Match) -> str:
    a, b = int(m.group("a")), int(m.group("b"))
    if (a, b) in _FRACTIONS:
        return _FRACTIONS[(a, b)]
    from num2words import num2words

    den = _clean(num2words(b, to="ordinal"))
    return f"{number_words(str(a))} {den}{'s' if a != 1 else ''}"


def spell_out(text: str) -> str:
    """Rewrite numbers, money, times, units and abbreviations of ``text`` as words.

    Parameters
    ----------
    text : str
        NFKC-normalised text.

    Returns
    -------
    str
        The same text with those written forms replaced by the words a person says
        (lower case); everything else is left as it is.
    """
    text = _NUMERO.sub(" number ", text)
    text = _ABBR.sub(lambda m: " " + _abbreviation(m, text) + " ", text)
    text = _MONEY.sub(lambda m: " " + _money(m) + " ", text)
    text = _TIME.sub(lambda m: " " + _time(m) + " ", text)
    text = _HOUR.sub(lambda m: " " + _time(_HourMatch(m)) + " ", text)
    text = _RANGE.sub(lambda m: " " + _range(m, text) + " ", text)
    text = _DECADE.sub(lambda m: " " + _decade(m) + " ", text)
    text = _ORDINAL.sub(lambda m: " " + number_words(m.group("n"), ordinal=True) + " ", text)
    text = _UNIT.sub(lambda m: " " + _unit(m) + " ", text)
    text = _PERCENT.sub(lambda m: " " + number_words(m.group("num")) + " percent ", text)
    text = _FRACTION.sub(lambda m: " " + _fraction(m) + " ", text)
    text = _HOUSE.sub(lambda m: " " + _house(m) + " ", text)
    snapshot = text
    return _NUMBER.sub(lambda m: " " + _cardinal(m, snapshot) + " ", text)


class _HourMatch:
    """A ``7pm`` match seen as ``7:00pm``."""

    def __init__(self, m: re.Match):
        self._g = {"h": m.group("h"), "m": "00", "ampm": m.group("ampm")}

    def group(self, name):
        return self._g[name]
