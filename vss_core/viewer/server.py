"""The viewer's HTTP server: the page, three.js, and a source's data, on 127.0.0.1.

Routes (``GET`` unless marked)::

    /                           the page (static/index.html)
    /static/<file>              the page's own scripts and style
    /vendor/three/<path>        three.js from node_modules/three (build/, examples/jsm/)
    /api/health                 {"ok", "pid", "kind", "target", "token"}
    /api/info                   what is shown: geometry, the page's buffer_mb, and for a
                                corpus the lists to browse
    /api/clip[?first=F&stop=S]  a playable clip (a synthesis: the whole; a corpus: F..S-1)
    /api/frame/<track>/<n>      one frame, binary (vss_core.viewer.wire); track main or
                                reference (a synthesis), corpus (a corpus)
    /api/audio/synthesis        the synthesis's audio (HTTP range requests, for seeking)
    /api/audio/session/<i>      a corpus session's audio
    POST /api/say               a corpus view only: say text with the version shown
                                (:mod:`.say`); answers the utterance's clip
    /api/frame/say/<u>/<k>      frame k of utterance u (the stabilised corpus frame its
                                plan shows there, the binary format of /api/frame)
    /api/audio/say/<u>          utterance u's generated speech (range requests)

``POST /api/say`` takes a JSON object ``{"text": "...", "tts": true, "method":
"viterbi"}`` (``tts`` and ``method`` optional; at most
:data:`~vss_core.synthesis.warm.MAX_TEXT_CHARS` characters of text, a body of at most
:data:`~vss_core.viewer.say.MAX_BODY_BYTES`) and answers the clip of ``/api/clip``'s
layout whose ``say`` member holds the utterance's id, units, corpus frames and the
seconds its target (``target``: speech + alignment, or dictionary durations), its
plan (``plan``: selection + timing) and the whole request (``request``) took.  The
version's planner is loaded once (``vss view`` starts loading it at start; else the
first request does) and nothing is written into the corpus.  One utterance is made at
a time: a request while another runs is refused at once with 503 and ``{"error":
..., "busy": true}`` (never queued).  Bad text (empty, too long, words no dictionary
knows, unknown method, a malformed body) answers 400; a viewer of a synthesis folder
or of a corpus never built answers 404.  The last four utterances stay playable.

Errors answer JSON ``{"error": message}`` (404 for what is missing or malformed, 400 for
a bad request), which the page shows as it is.  A synthesis folder is re-read when its
``synthesis.json`` or ``manifest.csv`` is replaced (a re-synthesis with
``--overwrite``), so the page shows the new one on reload, or the error if the folder
went bad.  Encoded frames are kept in an LRU cache bounded by a memory budget
(:data:`CACHE_MB`; one decode per frame even when requests overlap), so memory stays
bounded whatever is scrubbed and a clip that fits replays from memory.
"""

from __future__ import annotations

import json
import math
import mimetypes
import os
import re
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ..errors import (
    CorpusError,
    SynthesisBusyError,
    TTSError,
    ViewerInputError,
    ViewerServerError,
    VSSError,
)
from ..render.renderer import SRGB_GLSL
from .say import MAX_BODY_BYTES, Speaker
from .wire import encode_frame, frame_bytes, frame_median

__all__ = ["FrameCache", "ViewerApp", "ViewerServer", "STATIC_DIR", "default_three_dir"]

STATIC_DIR = Path(__file__).parent / "static"
_THREE_PARTS = ("build", "examples/jsm")
_FRAME = re.compile(r"^/api/frame/(main|reference|corpus)/(\d{1,9})$")
_SESSION_AUDIO = re.compile(r"^/api/audio/session/(\d{1,6})$")
_SAY_FRAME = re.compile(r"^/api/frame/say/(\d{1,9})/(\d{1,9})$")
_SAY_AUDIO = re.compile(r"^/api/audio/say/(\d{1,9})$")
_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


VENDOR_THREE = Path(__file__).parent / "vendor" / "three"
"""three.js vendored into an installed wheel (``setup.py`` copies it at build time)."""


def default_three_dir() -> Path:
    """Where three.js is: vendored into the package (a wheel install), else
    ``node_modules/three`` of the vss checkout (where ``npm ci`` puts it)."""
    if (VENDOR_THREE / "build" / "three.module.js").is_file():
        return VENDOR_THREE
    return Path(__file__).resolve().parents[2] / "node_modules" / "three"


CACHE_MB = 256
"""Default memory for a viewer's encoded frames, MiB: 196 frames of the rig (1.37 MB
each), a 5-second synthesis with room to spare -- but not beside its captured reference,
which needs as many again (``--cache-mb``).  A page reloaded, a second page, or a clip
longer than the page's buffer played again is served from it without reading or
encoding a frame; the page fetched a 194-frame clip in 2.8 s from it against 4.1 s
read and encoded (``bench/bench_viewer.py``)."""


BUFFER_MB = 512
"""Default memory for the frames a viewer page loads ahead of its playhead, MiB: 392
frames of the rig, 15.7 s at 25 fps (half each while a reference is shown beside).  A play
whose frames all fit starts once they are loaded and then fetches nothing, so that
drawing has the CPU; a longer one starts after 2 s of frames (or a full buffer, if that
is less) and streams the rest."""


class FrameCache:
    """A bounded LRU of encoded frames; concurrent requests for one key decode it once.

    Parameters
    ----------
    size : int
        Entries kept.
    """

    def __init__(self, size: int = 48):
        self.size = int(size)
        self._done: OrderedDict = OrderedDict()
        self._pending: dict = {}
        self._lock = threading.Lock()
        self.misses = 0

    def get(self, key, make: Callable[[], bytes]) -> bytes:
        """The value of ``key``, made by ``make()`` on a miss (errors are not cached)."""
        with self._lock:
            if key in self._done:
                self._done.move_to_end(key)
                return self._done[key]
            fut = self._pending.get(key)
            owner = fut is None
            if owner:
                fut = self._pending[key] = Future()
                self.misses += 1
        if not owner:
            return fut.result()
        try:
            value = make()
        except BaseException as err:
            with self._lock:
                del self._pending[key]
            fut.set_exception(err)
            raise
        with self._lock:
            del self._pending[key]
            self._done[key] = value
            while len(self._done) > self.size:
                self._done.popitem(last=False)
        fut.set_result(value)
        return value

    def __len__(self) -> int:
        return len(self._done)


class ViewerApp:
    """What the server serves: one source (a synthesis folder or a corpus version).

    Parameters
    ----------
    open_source : callable
        Returns a fresh :class:`~vss_core.viewer.synthesis.SynthesisSource` or
        :class:`~vss_core.viewer.corpus.CorpusSource`; called now (its errors propagate:
        the CLI reports them) and again when the source's files change.
    three_dir : path-like, optional
        three.js package folder (default :func:`default_three_dir`).
    cache_frames : int, optional
        Encoded frames kept (default: as many as ``cache_mb`` holds).
    cache_mb : float
        Memory for encoded frames (:data:`CACHE_MB` by default): a clip that fits plays
        again, looped or scrubbed, without reading or encoding a frame.
    buffer_mb : float
        Memory for the frames the page loads ahead of its playhead (:data:`BUFFER_MB` by
        default), halved while a reference is shown side by side.
    dictionary : path-like, optional
        User pronunciations for "Say:" (a corpus view), before CMUdict.

    Attributes
    ----------
    speaker : Speaker or None
        "Say:" of a corpus version (None for a synthesis folder or an unbuilt corpus).

    Raises
    ------
    ViewerServerError
        three.js is not installed.
    ViewerInputError, CorpusError
        From ``open_source``.
    """

    def __init__(self, open_source: Callable, *, three_dir=None, cache_frames: int | None = None,
                 cache_mb: float | None = None, buffer_mb: float | None = None,
                 dictionary=None):
        self.three_dir = Path(three_dir) if three_dir else default_three_dir()
        if not (self.three_dir / "build" / "three.module.js").is_file():
            raise ViewerServerError(f"{self.three_dir}: three.js is not installed there "
                                    "(no build/three.module.js); in a vss checkout run "
                                    "'npm ci' ('make setup' does); a wheel built from a "
                                    "checkout carries it")
        self._open = open_source
        self._lock = threading.Lock()
        self._source = open_source()
        self._sig = self._source.signature()
        self._generation = 0
        self.kind = self._source.kind
        self.target = str(getattr(self._source, "folder", None)
                          or getattr(self._source, "corpus", ""))
        if cache_frames is None:
            mb = CACHE_MB if cache_mb is None else float(cache_mb)
            if not (math.isfinite(mb) and mb > 0):
                raise ViewerInputError(f"frame cache of {cache_mb!r} MiB; expected a finite "
                                       "size > 0")
            size = frame_bytes(self._source.depth_shape, self._source.texture_shape)
            cache_frames = max(8, int(mb * 2**20 // size))
        self.cache = FrameCache(cache_frames)
        self.buffer_mb = BUFFER_MB if buffer_mb is None else float(buffer_mb)
        if not (math.isfinite(self.buffer_mb) and self.buffer_mb > 0):
            raise ViewerInputError(f"page frame buffer of {buffer_mb!r} MiB; expected a "
                                   "finite size > 0")
        self.token = secrets.token_hex(8)
        src = self._source
        self.speaker = Speaker(src.corpus, src.version, dictionary=dictionary) \
            if src.kind == "corpus" and src.version else None

    def source(self):
        """The current source, re-opened if its files changed (raises its errors)."""
        with self._lock:
            src = self._source
            if src is not None and src.signature() == self._sig:
                return src, self._generation
            self._source = None
            self._generation += 1
            src = self._open()  # a ViewerInputError leaves no source: the next call retries
            self._source, self._sig = src, src.signature()
            return src, self._generation

    def frame(self, track: str, n: int) -> bytes:
        """One encoded frame (cached): ``track`` main or reference (a synthesis), corpus."""
        src, gen = self.source()
        tracks = {"corpus": ("corpus",), "synthesis": ("main", "reference")}[src.kind]
        if track not in tracks:
            raise ViewerInputError(f"frame track {track!r} does not exist for a {src.kind}; "
                                   f"expected one of {tracks}")
        read = src.read_reference if track == "reference" else src.read
        return self.cache.get((gen, track, n), lambda: _encode(read(n), src.render))

    # -- "Say:" -----------------------------------------------------------------------
    def say_info(self) -> dict:
        """``/api/info``'s ``say``: whether text can be said here, and its limits."""
        if self.speaker is not None:
            return self.speaker.describe()
        why = ("a synthesis folder is shown; to say new text, view its corpus with "
               "'vss view --corpus CORPUS'") if self.kind == "synthesis" else \
            "the corpus was never built: run 'vss build' on it first"
        return {"available": False, "why": why}

    def say(self, body: bytes) -> dict:
        """Answer ``POST /api/say``: the utterance's clip, with the pivot of its first
        frame with a surface (encoded now, so the page's first fetch is a cache hit)
        and ``say.seconds.request`` (the whole request, in this process).

        Raises
        ------
        ViewerInputError
            No "Say:" here, or a malformed body.
        SynthesisInputError, PronunciationError, AlignmentError, TTSError,
        SynthesisBusyError
            From :meth:`Speaker.say`.
        """
        t0 = time.perf_counter()
        if self.speaker is None:
            raise ViewerInputError(f"{self.target}: cannot say text here: "
                                   f"{self.say_info()['why']}")
        utt, clip = self.speaker.say(body)
        pivot = 0.0
        for k in range(min(utt.n_frames, 50)):
            pivot = frame_median(self.say_frame(utt.id, k))
            if pivot > 0:
                break
        clip["pivot_mm"] = pivot
        clip["say"]["seconds"]["request"] = round(time.perf_counter() - t0, 6)
        return clip

    def say_frame(self, uid: int, k: int) -> bytes:
        """Frame ``k`` of utterance ``uid``, encoded (cached per corpus frame).

        Raises
        ------
        ViewerInputError
            No "Say:" here, no such utterance kept, or ``k`` out of range.
        """
        if self.speaker is None:
            raise ViewerInputError(f"{self.target}: no utterances here: "
                                   f"{self.say_info()['why']}")
        f = self.speaker.corpus_frame(uid, k)
        synth, render = self.speaker.synthesizer(), self._source.render
        return self.cache.get(("played", f), lambda: _encode(synth.frame(f), render))

    def close(self) -> None:
        """Release what "Say:" holds: the version's lease and its temporary folder."""
        if self.speaker is not None:
            self.speaker.close()


def _encode(frame, render) -> bytes:
    """One frame ``(depth, texture)`` in the wire format, drawn with ``render``."""
    d, t = frame
    (fy, fx), (H, W) = render.field_mm, d.shape
    return encode_frame(d, t, (fy / H, fx / W), render.normal_smooth_px)



def _json_bytes(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class _Handler(BaseHTTPRequestHandler):
    server_version = "vss-viewer"
    protocol_version = "HTTP/1.1"
    app: ViewerApp  # set on the subclass made per server
    verbose = False

    def log_message(self, fmt, *args):  # quiet unless asked
        if self.verbose:
            super().log_message(fmt, *args)

    # -- answers ----------------------------------------------------------------------
    def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, obj, status: int = 200):
        self._send(status, _json_bytes(obj), "application/json")

    def _error(self, status: int, message: str):
        self._json({"error": message}, status)

    def _file(self, path: Path, ctype: str | None = None):
        try:
            body = path.read_bytes()
        except OSError:
            self._error(404, f"{self.path}: not found")
            return
        ctype = ctype or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        if ctype in ("text/javascript", "application/javascript"):
            ctype = "text/javascript; charset=utf-8"
        self._send(200, body, ctype)

    def _ranged(self, path: Path, ctype: str):
        """A file with HTTP range support (media elements seek with it)."""
        try:
            size = path.stat().st_size
            fh = open(path, "rb")
        except OSError as err:
            self._error(404, f"{path}: cannot be read ({err})")
            return
        with fh:
            lo, hi, status = 0, size - 1, 200
            rng = self.headers.get("Range")
            if rng:
                m = _RANGE.match(rng.strip())
                if not m or (m.group(1) == m.group(2) == ""):
                    self._send(416, b"", ctype, {"Content-Range": f"bytes */{size}"})
                    return
                if m.group(1) == "":
                    lo = max(size - int(m.group(2)), 0)
                else:
                    lo = int(m.group(1))
                    hi = min(int(m.group(2)), size - 1) if m.group(2) else size - 1
                if lo > hi or lo >= size:
                    self._send(416, b"", ctype, {"Content-Range": f"bytes */{size}"})
                    return
                status = 206
            fh.seek(lo)
            body = fh.read(hi - lo + 1)
        extra = {"Accept-Ranges": "bytes"}
        if status == 206:
            extra["Content-Range"] = f"bytes {lo}-{hi}/{size}"
        self._send(status, body, ctype, extra)

    # -- routing ----------------------------------------------------------------------
    def do_HEAD(self):
        self.do_GET()

    def do_GET(self):
        url = urlsplit(self.path)
        path = url.path
        try:
            self._route(path, parse_qs(url.query))
        except ViewerInputError as err:
            self._error(404, str(err))
        except CorpusError as err:
            self._error(404, str(err))
        except (BrokenPipeError, ConnectionResetError):
            pass
        except Exception as err:  # a bug: say what, keep serving
            self._error(500, f"{type(err).__name__}: {err}")

    def do_POST(self):
        path = urlsplit(self.path).path
        try:
            size = int(self.headers.get("Content-Length", ""))
        except ValueError:
            size = -1
        if not 0 <= size <= MAX_BODY_BYTES:
            self.close_connection = True  # the body (if any) is not read
            return self._error(411 if size < 0 else 413,
                               f"{path}: body of {self.headers.get('Content-Length')!r} "
                               f"bytes; expected a Content-Length of at most {MAX_BODY_BYTES}")
        body = self.rfile.read(size)
        if path != "/api/say":
            return self._error(404, f"{path}: not found (POST goes to /api/say)")
        try:
            clip = self.app.say(body)
        except SynthesisBusyError as err:
            return self._send(503, _json_bytes({"error": str(err), "busy": True}),
                              "application/json", {"Retry-After": "1"})
        except TTSError as err:
            return self._error(500, str(err))
        except (ViewerInputError, CorpusError) as err:
            return self._error(404 if self.app.speaker is None or
                               isinstance(err, CorpusError) else 400, str(err))
        except VSSError as err:
            return self._error(400 if isinstance(err, ValueError) else 500, str(err))
        except (BrokenPipeError, ConnectionResetError):
            return None
        except Exception as err:  # a bug: say what, keep serving
            return self._error(500, f"{type(err).__name__}: {err}")
        return self._json(clip)

    def _route(self, path: str, query: dict):
        app = self.app
        if path in ("/", "/index.html"):
            page = (STATIC_DIR / "index.html").read_text().replace("{{kind}}", app.kind) \
                .replace("{{srgb_glsl}}", SRGB_GLSL)  # the preview shader's colour encoding
            return self._send(200, page.encode(), "text/html; charset=utf-8")
        if path.startswith("/static/"):
            name = path[len("/static/"):]
            if "/" in name or name.startswith("."):
                return self._error(404, f"{path}: not found")
            return self._file(STATIC_DIR / name)
        if path.startswith("/vendor/three/"):
            rel = path[len("/vendor/three/"):]
            target = (app.three_dir / rel).resolve()
            roots = [(app.three_dir / p).resolve() for p in _THREE_PARTS]
            if target.suffix != ".js" or not any(r in target.parents for r in roots):
                return self._error(404, f"{path}: not found")
            return self._file(target, "text/javascript")
        if path == "/api/health":
            return self._json({"ok": True, "pid": os.getpid(), "kind": app.kind,
                               "target": app.target, "token": app.token})
        if path == "/api/info":
            src, _ = app.source()
            return self._json(src.describe() | {"say": app.say_info(),
                                                 "buffer_mb": app.buffer_mb})
        if path == "/api/clip":
            src, _ = app.source()
            if src.kind == "synthesis":
                return self._json(src.clip())
            try:
                first, stop = int(query["first"][0]), int(query["stop"][0])
            except (KeyError, ValueError, IndexError):
                return self._error(400, f"{self.path}: expected ?first=F&stop=S (corpus "
                                        "frames, integers)")
            return self._json(src.clip(first, stop))
        m = _FRAME.match(path)
        if m:
            body = app.frame(m.group(1), int(m.group(2)))
            return self._send(200, body, "application/octet-stream")
        if path == "/api/audio/synthesis":
            src, _ = app.source()
            wav = src.audio_path() if src.kind == "synthesis" else None
            if wav is None:
                return self._error(404, f"{app.target}: no audio (no audio.wav, and "
                                        "synthesis.json names no audio file that exists)")
            return self._ranged(wav, "audio/wav")
        m = _SAY_FRAME.match(path)
        if m:
            body = app.say_frame(int(m.group(1)), int(m.group(2)))
            return self._send(200, body, "application/octet-stream")
        m = _SAY_AUDIO.match(path)
        if m:
            if app.speaker is None:
                raise ViewerInputError(f"{path}: not found ({app.say_info()['why']})")
            wav = app.speaker.audio_path(int(m.group(1)))
            if wav is None:
                return self._error(404, f"utterance {m.group(1)}: no audio (said with "
                                        "dictionary durations, tts false)")
            return self._ranged(wav, "audio/wav")
        m = _SESSION_AUDIO.match(path)
        if m:
            src, _ = app.source()
            if src.kind != "corpus":
                return self._error(404, f"{path}: not found")
            wav = src.audio_path(int(m.group(1)))
            if wav is None:
                return self._error(404, f"session {m.group(1)}: no audio.wav in its capture "
                                        "folder")
            return self._ranged(wav, "audio/wav")
        return self._error(404, f"{path}: not found")


def _quiet_disconnects(handle_error):
    """A page that moves on closes connections mid-answer: not worth a traceback."""
    import sys

    def handle(request, client_address):
        if isinstance(sys.exc_info()[1], ConnectionError):
            return
        handle_error(request, client_address)
    return handle


class ViewerServer:
    """The HTTP server of one :class:`ViewerApp`, bound on creation.

    Parameters
    ----------
    app : ViewerApp
    host : str
        Address to bind (default the loopback; the viewer is for this machine).
    port : int
        0 picks a free port.
    verbose : bool
        Log every request to stderr.

    Raises
    ------
    ViewerServerError
        The port is taken or not allowed.
    """

    def __init__(self, app: ViewerApp, host: str = "127.0.0.1", port: int = 0,
                 verbose: bool = False):
        handler = type("Handler", (_Handler,), {"app": app, "verbose": verbose})
        try:
            self.httpd = ThreadingHTTPServer((host, int(port)), handler)
        except OSError as err:
            raise ViewerServerError(f"cannot serve on {host}:{port} ({err.strerror or err}); "
                                    "expected a free port (pass --port 0 for any)") from None
        self.httpd.daemon_threads = True
        self.httpd.handle_error = _quiet_disconnects(self.httpd.handle_error)
        self.app = app
        self.host, self.port = self.httpd.server_address[:2]
        self._thread = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def serve_forever(self) -> None:
        """Serve until :meth:`shutdown` (or KeyboardInterrupt)."""
        self.httpd.serve_forever(poll_interval=0.2)

    def start(self) -> ViewerServer:
        """Serve from a background thread (tests, benchmarks)."""
        self._thread = threading.Thread(target=self.serve_forever, daemon=True,
                                        name="vss-viewer")
        self._thread.start()
        return self

    def shutdown(self) -> None:
        """Stop serving, release the port and what the app holds (idempotent)."""
        if self._thread is not None:
            self.httpd.shutdown()
            self._thread.join()
            self._thread = None
        self.httpd.server_close()
        self.app.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown()
