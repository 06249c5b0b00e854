// Frames on demand: fetched when wanted, a small read-ahead, a bounded cache.
import { parseFrame } from "./face.js";

export class FrameStore {
  /**
   * @param urlFor  k -> URL of frame k
   * @param n       frames in the clip
   * @param opts    {cache: frames kept, inflight: concurrent requests}
   */
  constructor(urlFor, n, { cache = 48, inflight = 4 } = {}) {
    this.urlFor = urlFor;
    this.n = n;
    this.size = cache;
    this.maxInflight = inflight;
    this.done = new Map();      // k -> parsed frame (insertion order = recency)
    this.pending = new Map();   // k -> Promise
    this.queue = [];            // wanted, not yet requested
    this.errors = new Map();    // k -> message
    this.fetched = 0;
    this.latency = 0.05;        // seconds from request to parsed frame (moving average)
    this.onError = null;
  }

  has(k) { return this.done.has(k); }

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

  /** Put an already fetched frame k. */
  put(k, f) {
    this.done.set(k, f);
    while (this.done.size > this.size) this.done.delete(this.done.keys().next().value);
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

  /** Want frames ks (in order): the first ones are requested as slots free up. */
  want(ks) {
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
