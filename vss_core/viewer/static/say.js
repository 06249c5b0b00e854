// "Say:" of a corpus view: the text goes to POST /api/say, the version shown plans it,
// and the utterance's clip plays as soon as its frames are loaded (like any clip's).
const $ = (id) => document.getElementById(id);

/** Wire the form to a viewer (the page's Viewer); info is /api/info. */
export function bindSay(viewer, info) {
  const say = info.say || { available: false };
  const form = $("say"), text = $("say-text"), go = $("say-go"), status = $("say-status");
  if (!say.available && info.kind !== "corpus") return;  // a synthesis folder: no form
  form.hidden = false;
  const show = (msg, isError = false) => {
    status.textContent = msg;
    status.title = msg;
    status.classList.toggle("error", isError);
  };
  if (!say.available) {
    for (const el of form.elements) el.disabled = true;
    show(say.why || "cannot say text here", true);
    return;
  }
  text.maxLength = say.max_chars;
  for (const m of say.methods) {
    const o = document.createElement("option");
    o.value = o.textContent = m;
    $("say-method").append(o);
  }
  viewer.sayLog = [];  // per request: pressed, answered, first frame (ms), server seconds
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    if (go.disabled) return;
    const pressed = performance.now();
    go.disabled = true;
    document.body.dataset.say = "busy";
    show("saying ...");
    try {
      const resp = await fetch("/api/say", {
        method: "POST", headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ text: text.value, tts: $("say-tts").checked,
          method: $("say-method").value }),
      });
      let body = null;
      try { body = await resp.json(); } catch (err) { /* not JSON */ }
      if (!resp.ok || body === null) {
        throw new Error((body && body.error) || `/api/say: HTTP ${resp.status}`);
      }
      const answered = performance.now();
      const entry = { id: body.say.id, pressed, answered, firstFrame: null,
        seconds: body.say.seconds };
      viewer.sayLog.push(entry);
      for (const x of document.querySelectorAll("#list .on")) x.classList.remove("on");
      viewer.onClipFirstFrame = (ms) => {
        entry.firstFrame = ms;
        document.body.dataset.said = String(body.say.id);
        const s = body.say.seconds;
        show(`#${body.say.id} ${body.n_frames} frames (${(body.n_frames / body.fps).toFixed(2)} s,`
          + ` ${body.say.labels}): target ${(1000 * s.target).toFixed(0)} ms, plan `
          + `${(1000 * s.plan).toFixed(0)} ms, request ${(1000 * s.request).toFixed(0)} ms, `
          + `first frame ${(ms - pressed).toFixed(0)} ms after Say`);
      };
      await viewer.load(body);
      await viewer.play();
      document.body.dataset.say = "done";
    } catch (err) {
      document.body.dataset.say = "error";
      show(err.message, true);
    } finally {
      go.disabled = false;
    }
  });
}
