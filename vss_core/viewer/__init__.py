"""``vss view``: a web viewer of syntheses and corpora, the 3D face from any angle.

Takes a synthesis folder (the output of ``vss synthesize``) or a corpus version, and
gives a page on ``http://127.0.0.1:<port>/`` that draws the textured depth surface with
WebGL (three.js, from the npm registry, served by vss itself): orbit, presets, play /
pause / loop / step / speed with the audio clock driving the frame shown, a timeline of
target phones, unit boundaries and joins, head motion and display-mode toggles, and the
captured sentence side by side for a leave-one-out resynthesis.  Frames stream on
demand, one binary answer each (:mod:`.wire`); nothing is loaded whole.  A corpus
view also speaks: "Say:" text is planned by the version shown, held warm in the
server (:mod:`.say`), and played at once.

Modules: :mod:`.synthesis` (a synthesis folder), :mod:`.corpus` (a corpus version),
:mod:`.wire` (a frame's encoding), :mod:`.say` ("Say:"), :mod:`.server` (HTTP), :mod:`.registry` (which
viewers run, for the ``synthesize`` flow's links); ``static/`` holds the page.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from functools import partial

from .corpus import CorpusSource
from .registry import default_registry, live_viewers, register, unregister, viewer_url
from .server import FrameCache, ViewerApp, ViewerServer
from .synthesis import SynthesisSource

__all__ = ["CorpusSource", "FrameCache", "SynthesisSource", "ViewerApp", "ViewerServer",
           "default_registry", "live_viewers", "make_app", "register", "serve", "unregister",
           "viewer_url"]


def make_app(synthesis=None, *, corpus=None, version: str | None = None, three_dir=None,
             cache_frames: int | None = None, cache_mb: float | None = None,
             buffer_mb: float | None = None, dictionary=None) -> ViewerApp:
    """The viewer of a synthesis folder, or (``corpus=``) of a corpus version.

    ``dictionary``: user pronunciations (``WORD PH1 PH2 ...``) for a corpus view's
    "Say:", before CMUdict.  ``cache_mb`` (or ``cache_frames``): memory for encoded
    frames in the server, ``buffer_mb``: memory for the frames the page loads ahead
    of its playhead (:class:`~vss_core.viewer.server.ViewerApp`).

    Raises
    ------
    ViewerInputError
        A missing or malformed synthesis folder.
    CorpusError, CorpusVersionError
        Not a corpus, or no such version.
    ViewerServerError
        three.js not installed.
    """
    if (synthesis is None) == (corpus is None):
        raise ValueError("make_app: give a synthesis folder or corpus=, not both or neither")
    opener = partial(SynthesisSource, synthesis) if corpus is None else \
        partial(CorpusSource, corpus, version)
    return ViewerApp(opener, three_dir=three_dir, cache_frames=cache_frames,
                     cache_mb=cache_mb, buffer_mb=buffer_mb, dictionary=dictionary)


def serve(app: ViewerApp, *, host: str = "127.0.0.1", port: int = 0, registry=None,
          ready: Callable[[str], None] | None = None, verbose: bool = False) -> None:
    """Serve ``app`` until interrupted (Ctrl-C or SIGTERM), recorded in ``registry``.

    A corpus view starts loading its "Say:" planner in the background at once, so the
    first request does not wait for it; what it holds is released at the end.

    Parameters
    ----------
    app : ViewerApp
    host, port : str, int
        Where to listen (port 0: a free one).
    registry : path-like, optional
        Folder of running-viewer records (:mod:`.registry`); none written if None.
    ready : callable, optional
        Called with the URL once the port is bound.
    verbose : bool
        Log every request.

    Raises
    ------
    ViewerServerError
        The port is taken or not allowed.
    """
    server = ViewerServer(app, host, port, verbose=verbose)
    if app.speaker is not None:
        app.speaker.warm_up()
    record = register(registry, url=server.url, kind=app.kind, target=app.target,
                      token=app.token) if registry is not None else None
    previous = None
    if threading.current_thread() is threading.main_thread():
        def stop(signum, frame):
            raise KeyboardInterrupt
        previous = signal.signal(signal.SIGTERM, stop)
    try:
        if ready is not None:
            ready(server.url)
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
        if record is not None:
            unregister(record)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
