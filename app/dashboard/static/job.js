// The recalibration job page: its actions through the REST API, and live updates in place.
// The page polls the recalibration's JSON; when it changed, the #job part of the page is
// fetched again and swapped in, so the embedded 3D view (outside #job) is never reloaded.
(() => {
  "use strict";
  const root = () => document.getElementById("job");
  if (!root()) return;
  const apiUrl = root().dataset.liveJob;

  const { api, flash } = window.multicalApi;  // static/api.js

  // a person is filling in a form of the page (a reason, the override): don't swap it away
  const editing = () => [...root().querySelectorAll("input, textarea")].some(
    (el) => (el.type === "checkbox" ? el.checked : el.value !== ""));

  // --- in-place refresh -------------------------------------------------------------------
  async function refresh() {
    const r = await fetch(location.pathname, { credentials: "same-origin" });
    if (!r.ok) return;
    const doc = new DOMParser().parseFromString(await r.text(), "text/html");
    const fresh = doc.getElementById("job");
    if (!fresh) return;
    const open = [...root().querySelectorAll("details[open][id]")].map((d) => d.id);
    for (const id of open) { const d = fresh.querySelector(`#${id}`); if (d) d.open = true; }
    root().replaceWith(document.adoptNode(fresh));
    tickElapsed();
  }

  function tickElapsed() {
    const el = document.getElementById("job-elapsed");
    if (!el || el.hidden || !el.dataset.since) return;
    const s = Math.max(0, Math.round((Date.now() - Date.parse(el.dataset.since)) / 1000));
    el.textContent = `· working for ${s >= 60 ? `${Math.floor(s / 60)} min ` : ""}${s % 60} s`;
  }
  setInterval(tickElapsed, 1000);

  async function poll() {
    try {
      const r = await api("GET", apiUrl);
      const el = root();
      const readings = document.getElementById("job-readings");
      if (readings && r.progress.readings_expected) {
        readings.textContent = `· ${r.progress.readings} of ${r.progress.readings_expected} readings`;
      }
      // the API writes UTC as "Z", the page as "+00:00": compare the instants
      const moved = r.state !== el.dataset.state
        || Date.parse(r.updated_at) !== Date.parse(el.dataset.updated)
        || String(r.progress.positions_done) !== el.dataset.positionsDone;
      if (moved && !editing()) await refresh();
    } catch (e) {
      if (e.status === 401 || e.status === 404) return; // logged out or gone: stop
    }
    setTimeout(poll, 2000);
  }
  setTimeout(poll, 2000);

  // --- actions ----------------------------------------------------------------------------
  const base = () => apiUrl;

  async function act(el, fn) {
    if (el.dataset.confirm && !window.confirm(el.dataset.confirm)) return;
    el.setAttribute("aria-busy", "true");
    try {
      await fn();
      flash("Done.", "ok");
      await refresh();
    } catch (e) {
      flash(e.message);
    } finally {
      el.removeAttribute("aria-busy");
    }
  }

  async function measureAgain() {
    // the failed (or ended) recalibration is set aside and a new one planned for the robot
    const el = root();
    const state = el.dataset.state;
    if (state === "awaiting_approval") {
      await api("POST", `${base()}/reject`, { reason: "validation failed: measuring again" });
    }
    const out = await api("POST", "/api/v1/recalibrations",
      { robot_id: Number(el.dataset.robotId), n_configurations: Number(el.dataset.n) });
    location.href = `/jobs/${out.id}`;
  }

  document.addEventListener("click", (ev) => {
    const button = ev.target.closest("button[data-job-action]");
    if (!button) return;
    ev.preventDefault();
    const action = button.dataset.jobAction;
    if (action === "confirm-mount") {
      act(button, () => api("POST", `${base()}/confirm-mount`, { position: Number(button.dataset.position) }));
    } else if (action === "approve") {
      act(button, () => api("POST", `${base()}/approve`));
    } else if (action === "measure-again") {
      act(button, measureAgain);
    }
  });

  document.addEventListener("submit", (ev) => {
    const form = ev.target.closest("form[data-job-form]");
    if (!form) return;
    ev.preventDefault();
    const kind = form.dataset.jobForm;
    const reason = form.elements.reason.value;
    if (kind === "override") {
      act(form, () => api("POST", `${base()}/approve`,
        { override: form.elements.override.checked, reason }));
    } else {
      act(form, () => api("POST", `${base()}/${kind}`, { reason }));
    }
  });
})();
