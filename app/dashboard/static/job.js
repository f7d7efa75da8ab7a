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
    rendered = performance.now();
    tickElapsed();
  }

  // the time the current step has taken: the server's count at render (its clock, from the
  // step's stored start: the browser's clock may be another, or a simulation's), on from there
  // at the server clock's rate (plant seconds per wall second: a demo's simulation runs faster)
  let rendered = performance.now();
  function tickElapsed() {
    const el = document.getElementById("job-elapsed");
    if (!el || el.dataset.elapsedS === undefined) return;
    const rate = Number(el.dataset.clockRate ?? "1");
    const wall = (performance.now() - rendered) / 1000;
    const s = Number(el.dataset.elapsedS) + Math.floor(wall * (Number.isFinite(rate) ? rate : 1));
    const since = el.querySelector("time");
    el.textContent = `· working for ${s >= 60 ? `${Math.floor(s / 60)} min ` : ""}${s % 60} s `;
    if (since) { el.append("(since ", since, ")"); }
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
        || String(r.progress.positions_done) !== el.dataset.positionsDone
        // an admin changed the robot's levels: the verdict stays, approving needs a new one
        || (r.levels_changed || "") !== el.dataset.levelsChanged;
      if (moved && !editing()) await refresh();
    } catch (e) {
      if (e.status === 401 || e.status === 404) return; // logged out or gone: stop
    }
    setTimeout(poll, 2000);
  }
  setTimeout(poll, 2000);

  // --- actions ----------------------------------------------------------------------------
  const base = () => apiUrl;

  // what was done, in words (the element's data-done), or the API's sentence
  async function act(el, fn, done) {
    if (el.dataset.confirm && !window.confirm(el.dataset.confirm)) return;
    el.setAttribute("aria-busy", "true");
    try {
      await fn();
      flash(el.dataset.done || done, "ok");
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
      const position = Number(button.dataset.position);
      act(button, () => api("POST", `${base()}/confirm-mount`, { position }),
        `Mount at position ${position} confirmed: the robot measures there now.`);
    } else if (action === "approve") {
      act(button, () => api("POST", `${base()}/approve`), "Approved: the version is active.");
    } else if (action === "revalidate") {
      act(button, () => api("POST", `${base()}/revalidate`),
        "Validating again: the robot runs the validation targets at the home position.");
    } else if (action === "measure-again") {
      act(button, measureAgain, "A new recalibration is planned.");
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
        { override: form.elements.override.checked, reason }), "Overridden: the version is active.");
    } else {
      act(form, () => api("POST", `${base()}/${kind}`, { reason }),
        kind === "reject" ? "Rejected: the active version stays." : "Cancelled: the job is ended.");
    }
  });
})();
