// The timeline: target phones, unit boundaries and joins of a clip, the playhead, the
// loop range and the frames loaded so far.  Click jumps (onto a join when one is within
// a few pixels), shift-drag sets the loop range, hovering a frame tells its provenance.
const JOIN_SNAP_PX = 5;

export class Timeline {
  constructor(canvas, tip, { onSeek, onLoop }) {
    this.canvas = canvas;
    this.tip = tip;
    this.onSeek = onSeek;
    this.onLoop = onLoop;
    this.clip = null;
    this.frame = 0;
    this.loop = null;  // [first, stop) or null
    this.isBuffered = null;  // k -> whether frame k is loaded (drawn as a thin bar)
    this.drag = null;
    canvas.addEventListener("mousedown", (e) => this.down(e));
    canvas.addEventListener("mousemove", (e) => this.move(e));
    canvas.addEventListener("mouseleave", () => { this.tip.hidden = true; });
    window.addEventListener("mouseup", (e) => this.up(e));
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  setClip(clip) {
    this.clip = clip;
    const rows = clip.rows;
    this.phones = [];
    for (let k = 0; k < clip.n_frames; k++) {
      const last = this.phones[this.phones.length - 1];
      if (last && last.phone === rows.phone[k]) last.stop = k + 1;
      else this.phones.push({ phone: rows.phone[k], first: k, stop: k + 1 });
    }
    this.joins = clip.joins.slice();  // unit switches that are not the capture's own
    this.loop = null;
    this.frame = 0;
    this.draw();
  }

  /** x (CSS pixels, relative to the canvas) of the left edge of frame k. */
  xOf(k) { return (k / this.clip.n_frames) * this.canvas.clientWidth; }

  /** x of the centre of the i-th join (for tests and tools). */
  joinX(i) { return this.xOf(this.joins[i] + 0.5); }

  frameAt(x) {
    const k = Math.floor((x / this.canvas.clientWidth) * this.clip.n_frames);
    return Math.max(0, Math.min(this.clip.n_frames - 1, k));
  }

  snap(x) {
    let best = null;
    for (const k of this.joins) {
      const d = Math.abs(this.xOf(k + 0.5) - x);
      if (d <= JOIN_SNAP_PX && (best === null || d < best.d)) best = { k, d };
    }
    return best ? best.k : this.frameAt(x);
  }

  setFrame(k) {
    if (k === this.frame) return;
    this.frame = k;
    this.draw();
  }

  setLoop(range) { this.loop = range; this.draw(); }

  down(e) {
    if (!this.clip) return;
    if (e.shiftKey) {
      const k = this.frameAt(e.offsetX);
      this.drag = { from: k };
      this.setLoop([k, k + 1]);
    } else {
      this.onSeek(this.snap(e.offsetX));
    }
  }

  move(e) {
    if (!this.clip) return;
    const k = this.frameAt(e.offsetX);
    if (this.drag) {
      const a = Math.min(this.drag.from, k), b = Math.max(this.drag.from, k) + 1;
      this.setLoop([a, b]);
    }
    this.tip.hidden = false;
    this.tip.textContent = this.describe(this.snap(e.offsetX));
    const box = this.canvas.getBoundingClientRect();
    this.tip.style.left = `${Math.min(e.clientX - box.left + 12, box.width - 260)}px`;
  }

  up() {
    if (this.drag) {
      this.drag = null;
      this.onLoop(this.loop);
    }
  }

  /** Provenance of frame k: session, source frame, phone, unit, join cost. */
  describe(k) {
    const c = this.clip, r = c.rows;
    const t = (k / c.fps).toFixed(2);
    let s = `frame ${k} (${t} s)  ${r.session[k]}:${r.source_frame[k]}  /${r.phone[k]}/`;
    if (r.unit) s += `  unit ${r.unit[k]}`;
    if (this.joins.includes(k)) {
      const cost = c.costs[String(k)];
      s += cost === undefined ? "  join (cost unknown)"
        : cost === null ? "  join, P = 0" : `  join, cost -ln P = ${cost.toFixed(3)}`;
    }
    return s;
  }

  draw() {
    const cv = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = cv.clientWidth, h = cv.clientHeight;
    if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
      cv.width = Math.round(w * dpr);
      cv.height = Math.round(h * dpr);
    }
    const g = cv.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.fillStyle = "#1d1f24";
    g.fillRect(0, 0, w, h);
    if (!this.clip) return;
    const band = h * 0.55;
    if (this.loop) {
      g.fillStyle = "rgba(90, 140, 255, 0.25)";
      g.fillRect(this.xOf(this.loop[0]), 0, this.xOf(this.loop[1]) - this.xOf(this.loop[0]), h);
    }
    g.font = "11px sans-serif";
    g.textBaseline = "middle";
    for (const [i, p] of this.phones.entries()) {
      const x0 = this.xOf(p.first), x1 = this.xOf(p.stop);
      const sil = p.phone === "sil";
      g.fillStyle = sil ? "#2a2d33" : (i % 2 ? "#3b4a5e" : "#465a73");
      g.fillRect(x0, 2, Math.max(x1 - x0 - 1, 1), band - 4);
      if (!sil && x1 - x0 > 14) {
        g.fillStyle = "#e8edf4";
        g.fillText(p.phone, x0 + 3, band / 2, x1 - x0 - 4);
      }
    }
    g.strokeStyle = "#c8a54a";
    g.lineWidth = 1;
    for (const k of this.clip.unit_starts || []) {
      const x = Math.round(this.xOf(k)) + 0.5;
      g.beginPath(); g.moveTo(x, band); g.lineTo(x, h * 0.8); g.stroke();
    }
    g.fillStyle = "#ff5a4e";
    for (const k of this.joins) {
      const x = this.xOf(k + 0.5);
      g.beginPath(); g.moveTo(x - 4, h - 1); g.lineTo(x + 4, h - 1); g.lineTo(x, h * 0.8);
      g.fill();
    }
    if (this.isBuffered) {  // the frames loaded in the page, along the top edge
      g.fillStyle = "#9aa4b1";
      for (let k = 0, n = this.clip.n_frames; k < n; k++) {
        if (!this.isBuffered(k)) continue;
        let e = k + 1;
        while (e < n && this.isBuffered(e)) e += 1;
        g.fillRect(this.xOf(k), 0, this.xOf(e) - this.xOf(k), 3);
        k = e;
      }
    }
    const x = this.xOf(this.frame + 0.5);
    g.strokeStyle = "#ffffff";
    g.lineWidth = 2;
    g.beginPath(); g.moveTo(x, 0); g.lineTo(x, h); g.stroke();
  }
}
