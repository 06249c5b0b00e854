// Frames on demand: fetched when wanted (the viewer asks for those ahead of the
// playhead), kept in a cache bounded by a memory budget.
import { parseFrame } from "./face.js";

export class FrameStore {
  /**
   * @param urlFor  k -> URL of frame k
   * @param n       frames in the clip
   * @param opts    {size: frames kept (least recently used dropped), inflight:
   *                concurrent requests}
   */
  constructor(urlFor, n, { size = 48, inflight = 4 } = {}) {
    this.urlFor = urlFor;
    this.n = n;
    this.size = Math.max(1, size);
    this.maxInflight = inflight;
    this.done = new Map();      // k -> parsed frame (insertion order = recency)
    this.pending = new Map();   // k -> Promise
    this.queue = [];            // wanted, not yet requested
    this.errors = new Map();    // k -> message
    this.keep = new Set();      // frames kept by the last want(): evicted last
    this.keepOrder = [];        // the same, in the order they will be used
    this.fetched = 0;
    this.latency = 0.05;        // seconds from request to parsed frame (moving average)
    this.onError = null;
  }

  has(k) { return this.done.has(k); }

  /** How many of frames ks are loaded or failed (nothing more to wait for). */
  settled(ks) {
    let m = 0;
    for (const k of ks) if (this.done.has(k) || this.errors.has(k)) m += 1;
    return m;
  }

  /** The newest loaded frame in (after, upto], or -1. */
  latest(after, upto) {
    for (let k = upto; k > after; k--) if (this.done.has(k)) return k;
    return -1;
  }

  get(k) {
    const f = this.done.get(k);
    if (f !== undefined) { this.done.delete(k); this.done.set(k, f); }
    return f;
  }

  /** Put an already fetched frame k.  Over the size, the least recently used frames
   *  that the last want() does not keep go first (frames buffered ahead of the playhead
   *  are used later than the ones behind it, so recency alone would drop them); when
   *  every frame is kept, the one it keeps last (the farthest ahead). */
  put(k, f) {
    this.done.set(k, f);
    this.trim();
  }

  /** Hold at most `size` frames from now on (dropping the ones over it at once). */
  resize(size) {
    this.size = Math.max(1, size);
    this.trim();
  }

  trim() {
    while (this.done.size > this.size) {
      let out;
      for (const j of this.done.keys()) {
        if (!this.keep.has(j)) { out = j; break; }
      }
      if (out === undefined) out = this.keepOrder.findLast((j) => this.done.has(j));
      this.done.delete(out);
    }
  }

  /** Take frame k from a fetch already under way (a promise of a parsed frame or null). */
  adopt(k, promise) {
    const p = promise.then((f) => {
      this.pending.delete(k);
      if (f === null) return this.load(k);
      this.put(k, f);
      return f;
    });
    this.pending.set(k, p);
    return p;
  }

  /** Frame k as a promise (fetched now, ahead of the read-ahead queue). */
  load(k) {
    if (this.done.has(k)) return Promise.resolve(this.get(k));
    if (this.pending.has(k)) return this.pending.get(k);
    const t0 = performance.now();
    const p = fetch(this.urlFor(k)).then(async (resp) => {
      if (!resp.ok) {
        let msg = `frame ${k}: HTTP ${resp.status}`;
        try { msg = (await resp.json()).error || msg; } catch (e) { /* not JSON */ }
        throw new Error(msg);
      }
      return parseFrame(await resp.arrayBuffer());
    }).then((f) => {
      this.pending.delete(k);
      this.fetched += 1;
      this.latency = 0.8 * this.latency + 0.2 * ((performance.now() - t0) / 1000);
      this.put(k, f);
      this.pump();
      return f;
    }, (err) => {
      this.pending.delete(k);
      this.errors.set(k, err.message);
      if (this.onError) this.onError(k, err);
      this.pump();
      throw err;
    });
    this.pending.set(k, p);
    return p;
  }

  /** Want frames ks (in order): the first ones are requested as slots free up.  Frames
   *  keep (default: ks; in the order they will be used) are evicted last. */
  want(ks, keep = ks) {
    this.keep = new Set(keep);
    this.keepOrder = keep;
    this.queue = ks.filter((k) => k >= 0 && k < this.n && !this.done.has(k)
      && !this.pending.has(k) && !this.errors.has(k));
    this.pump();
  }

  pump() {
    while (this.pending.size < this.maxInflight && this.queue.length) {
      const k = this.queue.shift();
      if (!this.done.has(k) && !this.pending.has(k)) this.load(k).catch(() => {});
    }
  }
}
