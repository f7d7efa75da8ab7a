// Live parts: every element with data-live="/live/..." is re-fetched every few seconds with
// If-None-Match; a changed part replaces the element's content in place (no page reload),
// unless the user is typing inside it. window.multicalLive.refresh() polls at once (after an
// action). The 3D view and everything outside these elements are never touched.
(() => {
  "use strict";
  const EVERY_MS = 3000;
  const parts = [...document.querySelectorAll("[data-live]")].map((el) => ({ el, etag: "" }));
  if (!parts.length) return;

  const typingIn = (el) => {
    const a = document.activeElement;
    return a && el.contains(a) && (a.tagName === "INPUT" || a.tagName === "TEXTAREA") && a.value;
  };

  async function poll(part) {
    const headers = { Accept: "text/html" };
    if (part.etag) headers["If-None-Match"] = part.etag;
    const r = await fetch(part.el.dataset.live, { headers, credentials: "same-origin", cache: "no-store" });
    if (r.status === 401 || r.status === 404) { part.stopped = true; return; }
    if (r.status !== 200 || typingIn(part.el)) return;
    part.etag = r.headers.get("ETag") || "";
    const html = await r.text();
    if (html === part.html) return;
    part.html = html;
    part.el.innerHTML = html;
    part.el.dataset.updated = String(Date.now());
    if (window.multicalTimes) window.multicalTimes.render(part.el);
  }

  async function tick() {
    for (const p of parts) {
      if (p.stopped) continue;
      try { await poll(p); } catch (e) { /* offline for a moment: try again next tick */ }
    }
  }
  let timer = null;
  const schedule = () => { timer = setTimeout(async () => { await tick(); schedule(); }, EVERY_MS); };
  window.multicalLive = { refresh: () => { clearTimeout(timer); tick().then(schedule); } };
  schedule();
})();
