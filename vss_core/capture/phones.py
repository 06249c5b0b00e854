"""The internal phone inventory and its mappings from ARPAbet and IPA.

The inventory is kept as data (``vss_core/data/phones.csv`` and
``vss_core/data/phone_aliases.csv``): the 24 consonants and 20 vowels of Southern
British English (RP) plus silence, written in IPA.  The paper's corpus realised 38 of
these; the full set is kept so that IPA labels from a British aligner map without
loss, while ARPAbet (which lacks /ɒ/, /ɪə/, /eə/, /ʊə/) maps onto a 40-phone subset.

Each phone carries

* ``merge_class`` -- the unit class of the dynamic-phoneme graph: voiced/voiceless
  consonant pairs share one (p/b, t/d, k/g, f/v, θ/ð, s/z, ʃ/ʒ, tʃ/dʒ); nasals and
  everything else keep their own;
* ``viseme`` -- a coarser visual class used only as a fall-back when a target phone's
  class is missing from a corpus.
"""

from __future__ import annotations

import csv
import unicodedata
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from ..errors import PhoneSymbolError

__all__ = [
    "Phone",
    "PhoneInventory",
    "PHONE_SETS",
    "SILENCE",
    "inventory",
]

SILENCE = "sil"
PHONE_SETS = ("arpabet", "ipa")
_SILENCE_LABELS = frozenset({"", "sil", "sp", "spn", "<eps>", "pau", "#"})
_STRESS_DIGITS = "012"


@dataclass(frozen=True)
class Phone:
    """One phone of the inventory.

    Attributes
    ----------
    symbol : str
        Internal symbol (IPA, or ``"sil"``).
    kind : str
        ``"consonant"``, ``"vowel"`` or ``"silence"``.
    arpabet : str
        ARPAbet symbol without stress, ``""`` where ARPAbet has none.
    merge_class : str
        Unit class in the graph (voiced/voiceless pairs merged).
    viseme : str
        Visual fall-back class.
    example : str
        A keyword containing the phone.
    """

    symbol: str
    kind: str
    arpabet: str
    merge_class: str
    viseme: str
    example: str


class PhoneInventory:
    """The internal inventory with its symbol mappings.

    Parameters
    ----------
    phones : sequence of Phone
        The inventory, silence included.
    aliases : dict of (str, str) to str
        ``(phone_set, alias) -> internal symbol`` for symbols that are not the
        canonical spelling of a phone.
    """

    def __init__(self, phones, aliases):
        self.phones: tuple[Phone, ...] = tuple(phones)
        self._by_symbol = {p.symbol: p for p in self.phones}
        self._arpabet = {p.arpabet: p.symbol for p in self.phones if p.arpabet}
        self._aliases = dict(aliases)
        for (_, _alias), target in self._aliases.items():
            if target not in self._by_symbol:
                raise ValueError(f"alias target {target!r} is not in the inventory")

    # -- lookup ---------------------------------------------------------------
    @property
    def symbols(self) -> tuple[str, ...]:
        """All internal symbols, silence first."""
        return tuple(p.symbol for p in self.phones)

    @property
    def merge_classes(self) -> tuple[str, ...]:
        """All unit classes, in inventory order, without repeats."""
        return tuple(dict.fromkeys(p.merge_class for p in self.phones))

    def __contains__(self, symbol: str) -> bool:
        return symbol in self._by_symbol

    def __getitem__(self, symbol: str) -> Phone:
        return self._by_symbol[symbol]

    def merge_class(self, symbol: str) -> str:
        """Unit class of an internal symbol (``"p"`` -> ``"p/b"``)."""
        return self._by_symbol[symbol].merge_class

    def viseme(self, symbol: str) -> str:
        """Viseme class of an internal symbol."""
        return self._by_symbol[symbol].viseme

    def to_arpabet(self, symbol: str) -> str:
        """ARPAbet spelling of an internal symbol (no stress digit).

        Raises
        ------
        PhoneSymbolError
            For the four RP vowels ARPAbet cannot spell.
        """
        arpa = self._by_symbol[symbol].arpabet
        if not arpa:
            raise PhoneSymbolError(f"phone {symbol!r} has no ARPAbet spelling")
        return arpa

    # -- parsing --------------------------------------------------------------
    def to_internal(self, label: str, phone_set: str, *, where: str = "") -> str:
        """Map a label of an external phone set onto the internal inventory.

        Parameters
        ----------
        label : str
            The symbol as written in a label file; surrounding white space is
            ignored, ``""``, ``sil``, ``sp`` and ``spn`` mean silence.
        phone_set : {"arpabet", "ipa"}
            The phone set the label is written in.
        where : str, optional
            Location for the error message (file and line).

        Returns
        -------
        str
            The internal symbol.

        Raises
        ------
        PhoneSymbolError
            If the label maps onto nothing.
        """
        if phone_set not in PHONE_SETS:
            raise PhoneSymbolError(
                f"{where + ': ' if where else ''}unknown phone set {phone_set!r}, "
                f"expected one of {PHONE_SETS}"
            )
        text = unicodedata.normalize("NFC", label.strip())
        if text.lower() in _SILENCE_LABELS:
            return SILENCE
        found = (
            self._from_arpabet(text) if phone_set == "arpabet" else self._from_ipa(text)
        )
        if found is None:
            loc = f"{where}: " if where else ""
            raise PhoneSymbolError(
                f"{loc}phone symbol {label!r} maps to nothing in the {phone_set} set "
                f"(expected e.g. {self._examples(phone_set)})"
            )
        return found

    def _from_arpabet(self, text: str) -> str | None:
        upper = text.upper()
        if ("arpabet", upper) in self._aliases:
            return self._aliases[("arpabet", upper)]
        base = upper.rstrip(_STRESS_DIGITS) if upper[-1:] in _STRESS_DIGITS else upper
        if len(base) < len(upper) - 1:
            return None  # more than one stress digit
        if ("arpabet", base) in self._aliases:
            return self._aliases[("arpabet", base)]
        return self._arpabet.get(base)

    def _from_ipa(self, text: str) -> str | None:
        text = text.replace(":", "ː")
        if text in self._by_symbol:
            return text
        if ("ipa", text) in self._aliases:
            return self._aliases[("ipa", text)]
        stripped = text.rstrip("ˈˌ").lstrip("ˈˌ")
        if stripped != text:
            return self._from_ipa(stripped)
        return None

    def _examples(self, phone_set: str) -> str:
        if phone_set == "arpabet":
            return "AA1, B, CH, SIL"
        return "ɑː, b, tʃ, sil"


def _read_csv(name: str) -> list[dict[str, str]]:
    with resources.files("vss_core.capture").joinpath("data", name).open(encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@lru_cache(maxsize=1)
def inventory() -> PhoneInventory:
    """The inventory shipped with vss (read once).

    Returns
    -------
    PhoneInventory
    """
    phones = [
        Phone(
            symbol=unicodedata.normalize("NFC", r["symbol"]),
            kind=r["kind"],
            arpabet=r["arpabet"],
            merge_class=unicodedata.normalize("NFC", r["merge_class"]),
            viseme=r["viseme"],
            example=r["example"],
        )
        for r in _read_csv("phones.csv")
    ]
    aliases = {
        (r["phone_set"], unicodedata.normalize("NFC", r["alias"])): unicodedata.normalize(
            "NFC", r["symbol"]
        )
        for r in _read_csv("phone_aliases.csv")
    }
    return PhoneInventory(phones, aliases)
