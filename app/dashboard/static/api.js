// The dashboard's one way to the REST API, shared by app.js and job.js (loaded before them):
// every call carries the session's CSRF token (X-CSRF-Token, from the readable multical_csrf
// cookie); an error answer throws with the API's sentence (and the field it names).
// window.multicalApi = { api(method, url, body?), flash(message, kind = "error"), csrf() }.
(() => {
  "use strict";
  const csrf = () => {
    const c = document.cookie.split("; ").find((x) => x.startsWith("multical_csrf="));
    return c ? decodeURIComponent(c.slice("multical_csrf=".length)) : "";
  };

  async function api(method, url, body) {
    const opts = { method, credentials: "same-origin",
      headers: { Accept: "application/json", "X-CSRF-Token": csrf() } };
    if (body !== undefined) {
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    const r = await fetch(url, opts);
    const text = await r.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (e) { data = text; }
    if (!r.ok) {
      const detail = data && data.detail ? data.detail : `HTTP ${r.status}`;
      const err = new Error(data && data.field ? `${detail} (${data.field})` : detail);
      err.status = r.status;
      err.detail = detail;
      throw err;
    }
    return data;
  }

  // the page's message line (#flash, role=alert): errors by default, kind "ok" for feedback
  function flash(message, kind = "error") {
    const box = document.getElementById("flash");
    if (!box) return;
    box.className = kind;
    box.textContent = message;
  }

  window.multicalApi = { api, flash, csrf };
})();
