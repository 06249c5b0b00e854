// The vss viewer page: one clip at a time (a synthesis, or a range of a corpus session),
// its frames streamed on demand, the audio clock driving the frame shown.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { Face, frameBytes, parseFrame } from "./face.js";
import { FrameStore } from "./frames.js";
import { bindSay } from "./say.js";
import { Timeline } from "./timeline.js";

THREE.ColorManagement.enabled = false;  // the shader writes sRGB itself, as the preview does

// Buffering: the page fetches the frames ahead of the playhead (to the end of the clip,
// round the loop range when looping), as many as its frame buffer holds (the server's
// buffer_mb, or ?buffer_mb= in the URL).  A play whose range fits the buffer starts once
// every frame of it is loaded, so that nothing is fetched while it plays (fetching and
// drawing share the machine's CPU: frames would be dropped); a longer one starts after
// START_S seconds of frames and streams the rest, frames that would arrive late skipped.
const START_S = 2;
// Playback resolution ("auto"): while playing, the canvas is drawn at a scale of its full
// resolution (SCALES).  The first play starts at the largest scale whose draw, timed at
// full resolution just before (cost taken as proportional to the pixels), fits in a
// share of a frame's time: BUDGET_BUFFERED of it when the play range is all loaded,
// BUDGET when frames are still to be fetched and uploaded as it plays; during playback
// the scale is lowered a step when frames are still dropped (DROPS of the last WINDOW
// frames the clock advanced through), and the scale learned is kept for the next play.
// Paused, scrubbed or stepped, frames are drawn at full resolution.  The rest of a
// loaded play's frame is margin for the machine's stalls: with 0.9, a 480x480 canvas
// whose draw took 28-35 ms of the 40 dropped frames in some plays on a 2-core machine.
const SCALES = [1, 0.75, 0.5];
const BUDGET = 0.5, BUDGET_BUFFERED = 0.6;
const WINDOW = 12, DROPS = 2;
const $ = (id) => document.getElementById(id);

async function getJSON(url) {
  const resp = await fetch(url);
  let body = null;
  try { body = await resp.json(); } catch (e) { /* not JSON */ }
  if (!resp.ok || body === null) {
    throw new Error((body && body.error) || `${url}: HTTP ${resp.status}`);
  }
  return body;
}

function showError(message) {
  document.body.dataset.state = "error";
  const box = $("error");
  box.hidden = false;
  box.textContent = message;
}

/** The clock of playback: the audio element's when there is audio, else the wall's. */
class Clock {
  constructor(audio, offset) {
    this.audio = audio;
    this.offset = offset;
    this.speed = 1;
    this.base = 0;
    this.t0 = null;
  }
  get playing() { return this.audio ? !this.audio.paused : this.t0 !== null; }
  time() {
    if (this.audio) return this.audio.currentTime - this.offset;
    return this.t0 === null ? this.base
      : this.base + ((performance.now() - this.t0) / 1000) * this.speed;
  }
  async play(t) {
    this.seek(t);
    if (this.audio) await this.audio.play();
    else this.t0 = performance.now();
  }
  pause() {
    if (this.audio) this.audio.pause();
    else if (this.t0 !== null) { this.base = this.time(); this.t0 = null; }
  }
  seek(t) {
    if (this.audio) this.audio.currentTime = this.offset + t;
    else { this.base = t; if (this.t0 !== null) this.t0 = performance.now(); }
  }
  setSpeed(s) {
    if (this.audio) this.audio.playbackRate = s;
    else { this.base = this.time(); if (this.t0 !== null) this.t0 = performance.now(); }
    this.speed = s;
  }
}

class Viewer {
  constructor(info) {
    this.info = info;
    this.canvas = $("view");
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: false,
      preserveDrawingBuffer: false });
    this.renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
    const g = info.geometry;
    this.renderer.setClearColor(new THREE.Color(g.background, g.background, g.background), 1);
    this.camera = new THREE.PerspectiveCamera(g.fov_deg, 1, 10, 20000);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.addEventListener("change", () => { this.dirty = true; });
    this.main = new Face(g);
    this.ref = new Face(g);
    this.scenes = [new THREE.Scene(), new THREE.Scene()];
    this.scenes[0].add(this.main.mesh);
    this.scenes[1].add(this.ref.mesh);
    this.clip = null;
    this.frame = 0;        // the frame wanted
    this.shown = -1;       // the frame on screen
    this.shownRef = -1;
    this.dirty = true;
    this.log = [];         // [frame, ms] of every frame drawn while playing
    this.firstFrameMs = null;
    this.pendingFirst = false;
    this.clipFirstMs = null;   // when the current clip's first frame reached the screen
    this.pendingClipFirst = false;
    this.onClipFirstFrame = null;  // called once with clipFirstMs
    this.loopRange = null;
    this.scaleStep = 0;     // index into SCALES while playing ("auto" resolution)
    this.scaleNow = 1;      // the scale the canvas is drawn at now
    this.drawMs = null;     // one draw at full resolution (timed before the first play)
    this.advances = [];     // per clock advance while playing: frames skipped (0: none)
    this.timeline = new Timeline($("timeline"), $("tip"), {
      onSeek: (k) => this.seek(k), onLoop: (r) => { this.loopRange = r; },
    });
    new ResizeObserver(() => this.resize()).observe(this.canvas);
    this.resize();
    this.bindControls();
    requestAnimationFrame((t) => this.tick(t));
  }

  resize() {
    const fixed = new URLSearchParams(location.search).get("size");  // "WxH" CSS pixels
    if (fixed && /^\d+x\d+$/.test(fixed)) {
      const [fw, fh] = fixed.split("x");
      Object.assign(this.canvas.style, { width: `${fw}px`, height: `${fh}px`, flex: "none" });
    }
    this.applyScale(true);
  }

  /** The resolution scale wanted now: full unless playing with "auto" resolution. */
  wantedScale() {
    return this.playing && $("quality").value === "auto" ? SCALES[this.scaleStep] : 1;
  }

  /** Size the drawing buffer for the wanted scale (CSS size unchanged). */
  applyScale(force = false) {
    const s = this.wantedScale();
    if (!force && s === this.scaleNow) return;
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    this.renderer.setPixelRatio((window.devicePixelRatio || 1) * s);
    this.renderer.setSize(w, h, false);
    this.scaleNow = s;
    this.dirty = true;
  }

  /** Time one draw at full resolution (median of 3, each waited for with a 1-pixel
   *  read) and start playback at the largest scale that fits the budget. */
  calibrate(fps, share) {
    const gl = this.renderer.getContext(), px = new Uint8Array(4);
    const times = [];
    for (let i = 0; i < 3; i++) {
      const t0 = performance.now();
      this.draw();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
      times.push(performance.now() - t0);
    }
    times.sort((a, b) => a - b);
    this.drawMs = times[1];
    this.playBudget = share;
    const budget = (share * 1000) / fps;
    let step = 0;
    while (step < SCALES.length - 1 && this.drawMs * SCALES[step] ** 2 > budget) step += 1;
    this.scaleStep = Math.max(this.scaleStep, step);
  }

  /** While playing: record how far the shown frame moved; lower the scale a step when
   *  frames are being dropped. */
  governor(from, to) {
    if (from < 0 || to <= from) return;
    this.advances.push(to - from - 1);
    if (this.advances.length > WINDOW) this.advances.shift();
    const dropped = this.advances.reduce((n, d) => n + d, 0);
    if ($("quality").value === "auto" && dropped >= DROPS && this.scaleStep < SCALES.length - 1) {
      this.scaleStep += 1;
      this.advances = [];
      this.applyScale();
    }
  }

  get side() { return $("side").checked && !!(this.clip && this.clip.reference); }

  // -- clips ----------------------------------------------------------------------
  async load(clip, frame0 = null) {
    this.pause();
    this.clip = clip;
    const n = clip.n_frames;
    const first = clip.first || 0;
    this.store = new FrameStore((k) => `/api/${clip.frame_url}${first + k}`, n);
    this.store.onError = () => this.updateStatus();
    this.refStore = clip.reference
      ? new FrameStore((k) => `/api/${clip.reference.frame_url}${k}`, clip.reference.n_frames)
      : null;
    this.sizeStores();
    this.bufferedCount = null;
    this.timeline.isBuffered = (k) => this.store.has(k);
    $("side-label").hidden = !clip.reference;
    $("head-motion").parentElement.hidden = !clip.head_motion;  // a corpus clip has none
    if (this.audio) { this.audio.pause(); this.audio.removeAttribute("src"); this.audio.load(); }
    this.audio = null;
    if (clip.audio) {
      this.audio = new Audio(`/api/${clip.audio.url}`);
      this.audio.preload = "auto";
      this.audio.preservesPitch = true;
      this.audio.addEventListener("ended", () => this.pause());
    }
    this.clock = new Clock(this.audio, clip.audio ? clip.audio.offset : 0);
    this.clock.setSpeed(Number($("speed").value));
    this.main.setPivot(clip.pivot_mm);
    this.ref.setPivot(clip.pivot_mm);
    this.timeline.setClip(clip);
    this.loopRange = null;
    this.frame = 0;
    this.shown = this.shownRef = -1;
    this.clipFirstMs = null;
    this.pendingClipFirst = false;
    this.preset("front");
    const notes = clip.notes || [];
    $("notes").textContent = notes.join("; ");
    await (frame0 ? this.store.adopt(0, frame0) : this.store.load(0));
    this.dirty = true;
  }

  // -- playback -------------------------------------------------------------------
  get playing() { return this.clock ? this.clock.playing : false; }

  /** The buffer, in frames: the synthesis's alone, or half each with its reference
   *  while side by side is shown (the frames over a new size are dropped at once). */
  sizeStores() {
    const size = Math.max(8, Math.floor(this.bufferBytes() / (this.side ? 2 : 1)
      / this.frameBytes()));
    this.store.resize(size);
    if (this.refStore) this.refStore.resize(size);
  }

  /** Bytes of one frame of this source on the wire. */
  frameBytes() {
    const [H, W] = this.info.geometry.depth_shape, [TH, TW] = this.info.geometry.texture_shape;
    return frameBytes(H, W, TH, TW);
  }

  /** The page's frame buffer, bytes: ?buffer_mb= in the URL, else the server's. */
  bufferBytes() {
    const url = Number(new URLSearchParams(location.search).get("buffer_mb"));
    const mb = Number.isFinite(url) && url > 0 ? url : this.info.buffer_mb;
    return mb * 2 ** 20;
  }

  /** Whether playback loops (the loop box: round the shift-dragged range, else the
   *  whole clip). */
  get looping() { return $("loop").checked; }

  /** The frame a play pressed now starts from: the one wanted, or the range's first
   *  when it is outside the range or at its last frame. */
  startFrame() {
    const [a, b] = this.range(), k = this.frame;
    return k >= b - 1 || k < a ? a : k;
  }

  /** The frames after k in play order -- to the end of the clip, or round the range
   *  when looping and k is inside it -- as many as the buffer holds besides k. */
  window(k) {
    const n = this.clip.n_frames, [a, b] = this.range();
    const loop = this.looping && k >= a && k < b;
    const out = [];
    for (let i = 1; out.length < this.store.size - 1; i++) {
      if (loop ? i >= b - a : k + i >= n) break;
      out.push(loop ? a + ((k - a + i) % (b - a)) : k + i);
    }
    return out;
  }

  /** Of window w (after the frame shown, in play order) those to fetch: all of them
   *  paused; playing, not those due sooner than a fetch takes (they would arrive late;
   *  still kept if they are loaded). */
  fetchable(w, playing) {
    if (!playing) return w;
    const perFrame = 1 / (this.clip.fps * Number($("speed").value));
    return w.filter((j, i) => (i + 1) * perFrame > this.store.latency);
  }

  /** Frames of a play from k in play order: all of them when the play's range fits
   *  the buffer (whole), else the first START_S seconds' worth. */
  startFrames(k) {
    const [a, b] = this.range();
    const total = this.looping ? b - a : b - k;
    const order = [k, ...this.window(k)];
    const whole = total <= this.store.size;
    return { frames: order.slice(0, whole ? total : Math.ceil(START_S * this.clip.fps)), whole };
  }

  /** The reference frames shown beside frames ks (side by side). */
  refFrames(ks) {
    const last = this.clip.reference.n_frames - 1;
    return [...new Set(ks.map((j) => Math.min(j, last)))];
  }

  /** Loaded or failed of what a play waits for (main and, side by side, reference). */
  bufferedOf(need) {
    let m = this.store.settled(need.frames), of = need.frames.length;
    if (this.side) {
      const r = this.refFrames(need.frames);
      m += this.refStore.settled(r);
      of += r.length;
    }
    return [m, of];
  }

  async play() {
    if (!this.clip || this.playing || this.waiting) return;
    this.frame = this.startFrame();
    this.dirty = true;
    const t0 = performance.now();
    let need = this.startFrames(this.frame);
    const [m, of] = this.bufferedOf(need);
    this.bufferedAtPlay = m;
    if (m < of) {
      // buffer first: each tick fetches ahead of the start frame (moved by a seek or a
      // new loop range meanwhile), counts what is in and ends the wait when all is
      const w = this.waiting = { need, m, of };
      $("play").innerHTML = "&#10074;&#10074;";
      document.body.dataset.state = "buffering";
      this.updateStatus();
      const ok = await new Promise((resolve) => { w.done = resolve; });
      if (!ok) return;  // paused while buffering
      need = w.need;
    }
    const k = this.frame;
    this.bufferWaitMs = performance.now() - t0;
    this.playWhole = need.whole;
    if ($("quality").value === "auto" && this.drawMs === null && this.main.loaded) {
      this.calibrate(this.clip.fps * Number($("speed").value),
        need.whole ? BUDGET_BUFFERED : BUDGET);
    }
    this.log = [];
    this.advances = [];
    $("play").innerHTML = "&#10074;&#10074;";
    document.body.dataset.state = "playing";
    const started = this.clock.play(k / this.clip.fps);
    // the clock counts as playing from here (audio.play() unpauses at once; its promise
    // resolves later): the playing scale applies now, not some frames into the play
    this.applyScale();
    await started;
    this.applyScale();
  }

  pause() {
    const w = this.waiting;
    if (w) { this.waiting = null; w.done(false); this.updateStatus(); }
    if (this.clock && this.clock.playing) {
      this.clock.pause();
      // the frame of where the clock stopped (it may have moved since the last tick)
      const k = Math.floor(this.clock.time() * this.clip.fps + 1e-6);
      this.frame = Math.max(0, Math.min(this.clip.n_frames - 1, k));
      this.store.load(this.frame).catch(() => {});
    }
    $("play").innerHTML = "&#9654;";
    if (["playing", "buffering"].includes(document.body.dataset.state)) {
      document.body.dataset.state = "ready";
    }
    this.applyScale();  // full resolution again
  }

  range() {
    return $("loop").checked && this.loopRange ? this.loopRange : [0, this.clip.n_frames];
  }

  seek(k) {
    if (!this.clip) return;
    k = Math.max(0, Math.min(this.clip.n_frames - 1, k));
    this.frame = k;
    if (this.playing) this.clock.seek(k / this.clip.fps);
    this.store.load(k).catch(() => {});
    this.dirty = true;
  }

  step(d) { this.pause(); this.seek(this.frame + d); }

  /** What the stores should hold and fetch with frame k wanted: {keep, fetch}, nearest
   *  first (k and the frames to play next; before the first frame is on screen, k
   *  alone, unless a play waits). */
  wanted(k) {
    if (this.firstFrameMs === null && !this.waiting) return { keep: [k], fetch: [k] };
    if (this.playing) {
      const w = this.window(k);
      return { keep: [k, ...w], fetch: this.fetchable(w, true) };
    }
    // paused: the frames of the next play (from where it will start: the range's first
    // frame when k is at its end or outside it)
    const s = this.startFrame();
    const next = [s, ...this.window(s)].filter((j) => j !== k).slice(0, this.store.size - 1);
    const keep = [k, ...next];
    return { keep, fetch: keep };
  }

  /** Which frame the clock asks for now (looping and stopping at the ends). */
  clockFrame() {
    const c = this.clip;
    let k = Math.floor(this.clock.time() * c.fps + 1e-6);
    const [a, b] = this.range();
    if ($("loop").checked && k >= b) {
      this.clock.seek(a / c.fps);
      this.log.push([-1, performance.now()]);  // a loop restart, not a drop
      k = a;
    }
    if (k >= c.n_frames) { this.pause(); k = c.n_frames - 1; }
    return Math.max(0, k);
  }

  tick(now) {
    requestAnimationFrame((t) => this.tick(t));
    if (this.pendingFirst) {  // the first frame reached the screen in the previous task
      this.firstFrameMs = now;
      this.pendingFirst = false;
      document.body.dataset.state = "ready";
    }
    if (this.pendingClipFirst) {  // likewise, the current clip's first frame
      this.clipFirstMs = now;
      this.pendingClipFirst = false;
      const done = this.onClipFirstFrame;
      this.onClipFirstFrame = null;
      if (done) done(now);
    }
    if (!this.clip) return;
    if (this.playing) this.frame = this.clockFrame();
    else if (this.waiting) this.frame = this.startFrame();  // a seek meanwhile moves it
    const k = this.frame;
    const want = this.wanted(k);
    this.store.want(want.fetch, want.keep);
    let changed = false;
    // the frame the clock asks for, else (playing, it is late) the newest one before it
    const show = this.store.has(k) ? k
      : (this.playing && this.shown < k ? this.store.latest(this.shown, k) : -1);
    if (show >= 0 && show !== this.shown) {
      if (this.playing) this.governor(this.shown, show);
      this.main.upload(this.store.get(show));
      this.shown = show;
      changed = true;
    }
    const angles = $("head-motion").checked && this.clip.head_motion
      ? this.clip.head_motion[this.shown >= 0 ? this.shown : 0] : [0, 0, 0];
    if (String(angles) !== String(this.main.angles)) { this.main.setAngles(angles); changed = true; }
    const shift = $("head-motion").checked && this.clip.head_translation
      ? this.clip.head_translation[this.shown >= 0 ? this.shown : 0] : [0, 0, 0];
    if (String(shift) !== String(this.shift)) { this.main.setShift(shift); this.shift = shift; changed = true; }
    if (this.side) {
      const r = Math.min(k, this.clip.reference.n_frames - 1);
      this.refStore.want(this.refFrames(want.fetch), this.refFrames(want.keep));
      if (r !== this.shownRef && this.refStore.has(r)) {
        this.ref.upload(this.refStore.get(r));
        this.shownRef = r;
        changed = true;
      }
    }
    const w = this.waiting;
    if (w) {  // a play waiting for its frames (from where it will start now)
      w.need = this.startFrames(k);
      const [m, of] = this.bufferedOf(w.need);
      if (m >= of) { this.waiting = null; w.done(true); this.updateStatus(); }
      else if (m !== w.m || of !== w.of) {
        Object.assign(w, { m, of });
        this.updateStatus();
      }
    }
    const held = `${this.store.fetched} ${this.store.done.size}`;
    if (held !== this.bufferedCount) {  // the timeline's bar of loaded frames
      this.bufferedCount = held;
      this.timeline.draw();
    }
    if (k !== this.statusFrame) { this.statusFrame = k; this.updateStatus(); }
    if (changed || this.dirty) {
      this.draw();
      this.dirty = false;
      if (changed && this.playing) this.log.push([this.shown, now]);
      if (this.firstFrameMs === null && this.main.loaded) this.pendingFirst = true;
      if (this.clipFirstMs === null && this.shown >= 0) this.pendingClipFirst = true;
      this.timeline.setFrame(this.shown);
      this.updateStatus();
    }
  }

  draw() {
    const r = this.renderer;
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    const panes = this.side ? [[this.main, 0, 0, w / 2], [this.ref, 1, w / 2, w / 2]]
      : [[this.main, 0, 0, w]];
    this.camera.aspect = panes[0][3] / h;
    this.camera.updateProjectionMatrix();
    this.camera.updateMatrixWorld();
    r.setScissorTest(true);
    for (const [face, s, x, pw] of panes) {
      r.setViewport(x, 0, pw, h);
      r.setScissor(x, 0, pw, h);
      face.beforeDraw(this.camera);
      r.render(this.scenes[s], this.camera);
    }
    r.setScissorTest(false);
    $("label-main").textContent = this.side ? "synthesis" : "";
    $("label-ref").textContent = this.side
      ? `captured ${this.clip.reference.session}:${this.clip.reference.first + this.shownRef}` : "";
    $("label-ref").hidden = !this.side;
  }

  updateStatus() {
    const c = this.clip, k = this.shown, rows = c.rows;
    const err = this.store.errors.get(this.frame);
    if (err) {  // the frame asked for cannot be shown: say why, as long as it is asked for
      this.status(`frame ${this.frame} of ${c.n_frames} cannot be shown: ${err}`, true);
      return;
    }
    if (k < 0) return;
    document.body.dataset.frame = String(k);
    const w = this.waiting;
    if (w && w.m !== undefined) {
      this.status(`buffering: ${w.m} of ${w.of} frames loaded; it plays when all are`);
      return;
    }
    this.status(`frame ${k} of ${c.n_frames}  ${(k / c.fps).toFixed(2)} s  `
      + `${rows.session[k]}:${rows.source_frame[k]}  /${rows.phone[k]}/`);
  }

  status(text, isError = false) {
    const s = $("status");
    s.textContent = text;
    s.style.color = isError ? "#ff8a7e" : "";
  }

  // -- camera -----------------------------------------------------------------------
  preset(name) {
    const g = this.info.geometry;
    const target = new THREE.Vector3(0, 0, -this.main.pivotZ);
    const d = this.main.pivotZ + g.camera_offset_mm;
    const deg = { front: 0, reset: 0, "three-quarter": 45, profile: 90 }[name];
    const a = (deg * Math.PI) / 180;
    this.controls.target.copy(target);
    this.camera.position.set(target.x + d * Math.sin(a), target.y, target.z + d * Math.cos(a));
    this.camera.up.set(0, 1, 0);
    this.camera.lookAt(target);
    this.controls.update();
    this.dirty = true;
  }

  bindControls() {
    $("play").addEventListener("click",
      () => (this.playing || this.waiting ? this.pause() : this.play()));
    $("step-back").addEventListener("click", () => this.step(-1));
    $("step-fwd").addEventListener("click", () => this.step(1));
    $("speed").addEventListener("change", (e) => {
      if (this.clock) this.clock.setSpeed(Number(e.target.value));
    });
    $("quality").addEventListener("change", () => {
      this.scaleStep = 0;
      this.drawMs = null;
      this.applyScale();
    });
    $("mode").addEventListener("change", (e) => {
      this.main.setMode(e.target.value);
      this.ref.setMode(e.target.value);
      this.dirty = true;
    });
    for (const id of ["head-motion", "side", "loop"]) {
      $(id).addEventListener("change", () => { this.dirty = true; });
    }
    $("side").addEventListener("change", () => { if (this.store) this.sizeStores(); });
    for (const b of document.querySelectorAll("[data-preset]")) {
      b.addEventListener("click", () => this.preset(b.dataset.preset));
    }
    window.addEventListener("keydown", (e) => {
      if (e.target.tagName === "INPUT" && e.target.type !== "checkbox") return;
      if (e.key === " ") { e.preventDefault(); $("play").click(); }
      else if (e.key === "," || e.key === "ArrowLeft") this.step(-1);
      else if (e.key === "." || e.key === "ArrowRight") this.step(1);
    });
  }

  /** For tests and benchmarks: what is on screen and what playback did. */
  state() {
    return {
      frame: this.frame, shown: this.shown, shownRef: this.shownRef, playing: this.playing,
      firstFrameMs: this.firstFrameMs, clipFirstMs: this.clipFirstMs, log: this.log.slice(),
      fetched: this.store ? this.store.fetched : 0,
      audioTime: this.audio ? this.audio.currentTime : null,
      angles: this.main.angles, n: this.clip ? this.clip.n_frames : 0,
      side: this.side, camera: this.camera.position.toArray(),
      scale: this.scaleNow, playScale: SCALES[this.scaleStep], drawMs: this.drawMs,
      quality: $("quality").value, playBudget: this.playBudget,
      buffering: !!this.waiting, bufferSize: this.store ? this.store.size : 0,
      loaded: this.store ? this.store.done.size : 0, bufferedAtPlay: this.bufferedAtPlay,
      bufferWaitMs: this.bufferWaitMs, playWhole: this.playWhole,
    };
  }
}

// -- corpus browsing ----------------------------------------------------------------
function browse(viewer, info) {
  $("browse").hidden = false;
  let tab = "sessions";
  const items = () => {
    if (tab === "sessions") {
      return info.sessions.map((s) => ({ text: `${s.name}  (${s.n_frames} frames)`,
        first: s.first, stop: s.first + s.n_frames }));
    }
    if (tab === "sentences") {
      return info.sentences.map((s) => ({ text: `${s.name} ${s.start_s.toFixed(1)} s: ${s.phones}`,
        first: s.first, stop: s.first + s.n_frames }));
    }
    const u = info.units;
    if (!u) return [];
    return u.phone.map((p, i) => ({ text: `#${i} /${p}/  ${info.sessions[u.session[i]].name}`
      + `:${u.start[i] - info.sessions[u.session[i]].first}`, first: u.start[i], stop: u.end[i] + 1 }));
  };
  const render = () => {
    const want = $("filter").value.trim().toLowerCase();
    const list = $("list");
    list.textContent = "";
    const all = items().filter((it) => !want || it.text.toLowerCase().includes(want));
    for (const it of all.slice(0, 2000)) {
      const li = document.createElement("li");
      li.textContent = it.text;
      li.addEventListener("click", async () => {
        for (const x of list.querySelectorAll(".on")) x.classList.remove("on");
        li.classList.add("on");
        await open(viewer, it.first, it.stop);
      });
      list.append(li);
    }
    if (all.length > 2000) {
      const li = document.createElement("li");
      li.textContent = `... ${all.length - 2000} more (filter to narrow)`;
      list.append(li);
    }
  };
  for (const b of document.querySelectorAll("[data-tab]")) {
    b.addEventListener("click", () => {
      tab = b.dataset.tab;
      for (const x of document.querySelectorAll("[data-tab]")) x.classList.toggle("on", x === b);
      render();
    });
  }
  $("filter").addEventListener("input", render);
  render();
}

async function open(viewer, first, stop) {
  try {
    await viewer.load(await getJSON(`/api/clip?first=${first}&stop=${stop}`));
  } catch (err) {
    viewer.status(err.message, true);
  }
}

async function main() {
  performance.mark("vss:module");
  const early = window.vssEarly;
  let info;
  try {
    info = await early.info;
  } catch (err) {
    showError(err.message);
    return;
  }
  $("title").textContent = info.title;
  $("subtitle").textContent = info.kind === "synthesis"
    ? `synthesis (${info.method || "?"}) from ${info.corpus || "?"} ${info.version || ""}`
    : `corpus ${info.path}, version ${info.version || "none"}: ${info.n_frames} frames, `
      + `${info.sessions.length} sessions`;
  const viewer = new Viewer(info);
  window.vss = viewer;
  viewer.renderer.compile(viewer.scenes[0], viewer.camera);  // while the frames travel
  performance.mark("vss:webgl");
  try {
    if (info.kind === "synthesis") {
      const clip = await early.clip;
      performance.mark("vss:clip");
      await viewer.load(clip, early.frame0.then((b) => (b ? parseFrame(b) : null)));
      performance.mark("vss:frame0");
    } else {
      browse(viewer, info);
      bindSay(viewer, info);
      $("notes").textContent = (info.notes || []).join("; ");
      const s = info.sessions[0];
      if (s) await open(viewer, s.first, Math.min(s.first + s.n_frames, s.first + 250));
    }
  } catch (err) {
    showError(err.message);
  }
}

main();
