"""Phone labels: Praat TextGrid and HTK ``.lab`` readers, validation, frame labelling.

Both readers return a :class:`PhoneIntervals` in the internal inventory
(:mod:`vss_core.capture.phones`).  Times are seconds.  Gaps between intervals are silence.
A file whose intervals overlap, are out of order, start before 0 or end after the
session's last frame is rejected with a :class:`~vss_core.errors.LabelError` naming
the file, the interval and the values found.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import LabelError, PhoneSymbolError
from .phones import SILENCE, inventory

__all__ = [
    "PhoneIntervals",
    "read_labels",
    "read_textgrid",
    "read_htk_lab",
    "write_textgrid",
    "write_htk_lab",
    "HTK_UNITS_PER_SECOND",
    "fill_gaps",
]

HTK_UNITS_PER_SECOND = 10_000_000  # HTK label times are in 100 ns units
_TIME_EPS = 1e-6


@dataclass(frozen=True)
class PhoneIntervals:
    """Phone intervals of one session, sorted and non-overlapping.

    Attributes
    ----------
    start, end : (N,) float64
        Interval bounds in seconds, ``start < end``, ``end[i] <= start[i+1]``.
    phone : tuple of str, length N
        Internal phone symbols.
    label : tuple of str, length N
        The labels as written in the file.
    source : str
        The file they were read from.
    """

    start: np.ndarray
    end: np.ndarray
    phone: tuple[str, ...]
    label: tuple[str, ...]
    source: str = ""

    def __len__(self) -> int:
        return len(self.phone)

    @property
    def last_end(self) -> float:
        """End of the last interval in seconds (0 when empty)."""
        return float(self.end[-1]) if len(self) else 0.0

    def check_within(self, n_frames: int, fps: float, *, session: str = "") -> None:
        """Reject labels that start before 0 or end after the session's frames.

        The session lasts ``n_frames / fps`` seconds; one frame period of slack is
        allowed at the end, because aligners end the last interval at the end of the
        audio, which may run up to a frame past the last frame's start.

        Raises
        ------
        LabelError
        """
        if not len(self):
            return
        duration = n_frames / fps
        if self.start[0] < -_TIME_EPS:
            raise LabelError(
                f"{self.source}: interval 1 ({self.label[0]!r}) starts at "
                f"{self.start[0]:.4f} s; expected a start at or after 0 s",
                session=session, path=self.source,
            )
        if self.last_end > duration + 1.0 / fps + _TIME_EPS:
            raise LabelError(
                f"{self.source}: last interval ({self.label[-1]!r}) ends at "
                f"{self.last_end:.4f} s, after the session's {n_frames} frames at "
                f"{fps:g} fps end ({duration:.4f} s)",
                session=session, path=self.source,
            )

    def frame_phones(self, n_frames: int, fps: float) -> np.ndarray:
        """The phone active at each frame's time ``n / fps``.

        Parameters
        ----------
        n_frames : int
        fps : float

        Returns
        -------
        (n_frames,) object array of str
            Internal symbols; frames in no interval are silence.
        """
        t = np.arange(n_frames, dtype=np.float64) / fps
        out = np.full(n_frames, SILENCE, dtype=object)
        if not len(self):
            return out
        idx = np.searchsorted(self.start, t + _TIME_EPS, side="right") - 1
        inside = (idx >= 0) & (t < self.end[np.clip(idx, 0, None)] - _TIME_EPS)
        phones = np.asarray(self.phone, dtype=object)
        out[inside] = phones[idx[inside]]
        return out


def fill_gaps(start, end, phone, t0: float, t1: float | None, min_gap: float):
    """Sorted intervals with their gaps made explicit silence.

    Parameters
    ----------
    start, end : (N,) float
        Sorted, non-overlapping intervals (seconds).
    phone : (N,) str
    t0, t1 : float
        The span the intervals should cover (``t1`` None: up to the last end).
    min_gap : float
        Gaps shorter than this (seconds) are left alone (rounding of label times).

    Returns
    -------
    start, end : (M,) float64
    phone : (M,) object array of str
    row : (M,) int64
        The input row of each interval, -1 for a silence that filled a gap.
    """
    out = []
    prev = float(t0)
    for i, (a, b, ph) in enumerate(zip(start, end, phone)):
        if float(a) - prev >= min_gap:
            out.append((prev, float(a), SILENCE, -1))
        out.append((float(a), float(b), str(ph), i))
        prev = max(prev, float(b))
    if t1 is not None and float(t1) - prev >= min_gap:
        out.append((prev, float(t1), SILENCE, -1))
    if not out:
        return (np.zeros(0), np.zeros(0), np.zeros(0, dtype=object), np.zeros(0, np.int64))
    a, b, ph, row = zip(*out)
    return (np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(ph, dtype=object),
            np.asarray(row, np.int64))


def _validated(rows, source: str, phone_set: str, *, session: str = "") -> PhoneIntervals:
    """Map labels, check order and overlap; ``rows`` is [(start, end, label, where)]."""
    inv = inventory()
    starts, ends, phones, labels = [], [], [], []
    prev_end, prev_where = -math.inf, ""
    for start, end, label, where in rows:
        if not (math.isfinite(start) and math.isfinite(end)):
            raise LabelError(f"{source}: {where}: non-finite time ({start}, {end})",
                             session=session, path=source)
        if end <= start:
            raise LabelError(
                f"{source}: {where}: interval {label!r} ends at {end:.4f} s, not after its "
                f"start {start:.4f} s", session=session, path=source)
        if start < prev_end - _TIME_EPS:
            what = "out of order" if start < (starts[-1] if starts else -math.inf) else "overlaps"
            raise LabelError(
                f"{source}: {where}: interval {label!r} at {start:.4f}-{end:.4f} s {what} "
                f"with the previous one ({prev_where}, ending {prev_end:.4f} s); expected "
                "sorted, non-overlapping intervals", session=session, path=source)
        try:
            phone = inv.to_internal(label, phone_set, where=f"{source}: {where}")
        except PhoneSymbolError as err:
            raise PhoneSymbolError(str(err), session=session, path=source) from None
        starts.append(start)
        ends.append(end)
        phones.append(phone)
        labels.append(label)
        prev_end, prev_where = end, where
    return PhoneIntervals(
        start=np.asarray(starts, dtype=np.float64),
        end=np.asarray(ends, dtype=np.float64),
        phone=tuple(phones),
        label=tuple(labels),
        source=str(source),
    )


def _read_text(path: Path, session: str) -> str:
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise LabelError(f"{path}: cannot read label file ({err})", session=session,
                         path=str(path)) from None
    enc = None
    for bom, name in ((b"\xff\xfe", "utf-16"), (b"\xfe\xff", "utf-16"),
                      (b"\xef\xbb\xbf", "utf-8-sig")):
        if raw.startswith(bom):
            enc = name
            break
    if enc is None:
        enc = _utf16_without_bom(raw) or "utf-8"
    try:
        text = raw.decode(enc)
    except UnicodeDecodeError as err:
        what = {"utf-8": "UTF-8", "utf-8-sig": "UTF-8"}.get(enc, enc.upper())
        raise LabelError(f"{path}: not readable as {what} text ({err}); expected UTF-8 or "
                         "UTF-16 text (with or without a byte-order mark)", session=session,
                         path=str(path)) from None
    if "\x00" in text:
        k = text.index("\x00")
        raise LabelError(f"{path}: NUL character at text position {k} (read as {enc}); "
                         "expected UTF-8 or UTF-16 text", session=session,
                         path=str(path))
    return text


def _utf16_without_bom(raw: bytes) -> str | None:
    """``"utf-16-le"`` or ``"utf-16-be"`` for UTF-16 text without a byte-order mark, from
    where its NUL bytes fall (mostly-ASCII text has a NUL beside every character: at odd
    offsets little-endian, even big-endian); None for text with few NULs."""
    head = raw[:4096]
    if len(head) < 2 or head.count(0) < len(head) // 4:
        return None
    even, odd = head[0::2].count(0), head[1::2].count(0)
    if odd > 2 * even:
        return "utf-16-le"
    if even > 2 * odd:
        return "utf-16-be"
    return None


def read_textgrid(path, phone_set: str, *, tier: str = "phones", session: str = "") -> PhoneIntervals:
    """Read the phone tier of a Praat TextGrid (long or short text format).

    The tier named ``tier`` is used, or the one tier whose name ends in it (the
    Montreal Forced Aligner names tiers ``"<speaker> - phones"`` for several
    speakers).  Empty labels and ``sil``/``sp``/``spn`` are silence.

    Parameters
    ----------
    path : path-like
    phone_set : {"arpabet", "ipa"}
    tier : str
    session : str, optional
        Session name for error messages.

    Returns
    -------
    PhoneIntervals

    Raises
    ------
    LabelError
        Malformed file, no such tier, overlapping/unsorted intervals.
    PhoneSymbolError
        A label that maps onto no phone.
    """
    from praatio.utilities import textgrid_io

    path = Path(path)
    text = _read_text(path, session)
    try:
        parsed = textgrid_io.parseTextgridStr(text, includeEmptyIntervals=True)
    except Exception as err:  # praatio raises IndexError/ValueError on garbage
        raise LabelError(
            f"{path}: not a readable Praat TextGrid ({type(err).__name__}: {err}); expected "
            "a long or short text TextGrid with an interval tier named 'phones'",
            session=session, path=str(path)) from None
    tiers = parsed.get("tiers", [])
    names = [t.get("name", "") for t in tiers]
    chosen = [t for t in tiers if t.get("name") == tier]
    if not chosen:
        chosen = [t for t in tiers if str(t.get("name", "")).lower().endswith(tier.lower())]
    if len(chosen) != 1:
        raise LabelError(
            f"{path}: expected one interval tier named {tier!r}, found tiers {names}",
            session=session, path=str(path))
    found = chosen[0]
    if found.get("class") != "IntervalTier":
        raise LabelError(f"{path}: tier {found.get('name')!r} is a {found.get('class')}, "
                         "expected an IntervalTier", session=session, path=str(path))
    rows = []
    for k, entry in enumerate(found["entries"], start=1):
        try:
            start, end = float(entry[0]), float(entry[1])
        except (TypeError, ValueError):
            raise LabelError(f"{path}: interval {k}: times {entry[0]!r}, {entry[1]!r} are not "
                             "numbers", session=session, path=str(path)) from None
        rows.append((start, end, str(entry[2]), f"interval {k} of tier {found['name']!r}"))
    return _validated(rows, str(path), phone_set, session=session)


def read_htk_lab(path, phone_set: str, *, session: str = "") -> PhoneIntervals:
    """Read an HTK label file: ``start end label`` per line, times in 100 ns units.

    Extra fields after the label (scores) are ignored; blank lines are skipped.

    Parameters
    ----------
    path : path-like
    phone_set : {"arpabet", "ipa"}
    session : str, optional

    Returns
    -------
    PhoneIntervals
    """
    path = Path(path)
    text = _read_text(path, session)
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "///":
            raise LabelError(f"{path}: line {lineno}: multiple label levels ('///') are not "
                             "supported; expected one level", session=session, path=str(path))
        if len(fields) < 3:
            raise LabelError(f"{path}: line {lineno}: {line.strip()!r} has {len(fields)} "
                             "field(s); expected 'start end label' in 100 ns units",
                             session=session, path=str(path))
        try:
            start, end = int(fields[0]), int(fields[1])
        except ValueError:
            raise LabelError(f"{path}: line {lineno}: times {fields[0]!r} {fields[1]!r} are "
                             "not integers (HTK labels give 100 ns units)",
                             session=session, path=str(path)) from None
        rows.append((start / HTK_UNITS_PER_SECOND, end / HTK_UNITS_PER_SECOND, fields[2],
                     f"line {lineno}"))
    return _validated(rows, str(path), phone_set, session=session)


def read_labels(path, phone_set: str, *, session: str = "") -> PhoneIntervals:
    """Read a ``.TextGrid`` or ``.lab`` file by its suffix.

    Raises
    ------
    LabelError
        For another suffix, or anything the readers reject.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".textgrid":
        return read_textgrid(path, phone_set, session=session)
    if suffix == ".lab":
        return read_htk_lab(path, phone_set, session=session)
    raise LabelError(f"{path}: unknown label format {path.suffix!r}; expected .TextGrid or .lab",
                     session=session, path=str(path))


def _external(phones, phone_set: str, silence: str = "sil") -> list[str]:
    inv = inventory()
    out = []
    for p in phones:
        if p == SILENCE:
            out.append(silence)
        elif p == "ə" and phone_set == "arpabet":
            out.append("AH0")  # as CMUdict and MFA spell schwa
        elif phone_set == "arpabet":
            out.append(inv.to_arpabet(p) + ("1" if inv[p].kind == "vowel" else ""))
        else:
            out.append(p)
    return out


def write_textgrid(path, timings, phone_set: str = "arpabet", *, duration: float | None = None) -> None:
    """Write phone timings as a Praat long-text TextGrid with tier ``phones``.

    Parameters
    ----------
    path : path-like
    timings : sequence of (start, end, internal symbol)
    phone_set : {"arpabet", "ipa"}
        Spelling of the written labels; silence is written as ``""``/``sil``.
    duration : float, optional
        ``xmax`` of the grid; defaults to the last interval's end.
    """
    from praatio import textgrid
    from praatio.utilities.constants import Interval

    labels = _external([t[2] for t in timings], phone_set, "" if phone_set == "ipa" else "sil")
    xmax = float(duration if duration is not None else (timings[-1][1] if timings else 0.0))
    entries = [Interval(float(s), float(e), lab) for (s, e, _), lab in zip(timings, labels)]
    tg = textgrid.Textgrid()
    tg.addTier(textgrid.IntervalTier("phones", entries, 0.0, xmax))
    tg.save(str(path), format="long_textgrid", includeBlankSpaces=True)


def write_htk_lab(path, timings, phone_set: str = "arpabet") -> None:
    """Write phone timings as an HTK label file (100 ns units).

    Parameters
    ----------
    path : path-like
    timings : sequence of (start, end, internal symbol)
    phone_set : {"arpabet", "ipa"}
    """
    labels = _external([t[2] for t in timings], phone_set)
    with open(path, "w", encoding="utf-8") as fh:
        for (s, e, _), lab in zip(timings, labels):
            fh.write(f"{round(s * HTK_UNITS_PER_SECOND)} {round(e * HTK_UNITS_PER_SECOND)} "
                     f"{lab}\n")
