// MultiCal dashboard: every action is a call to the public REST API through static/api.js
// (the session's CSRF token on each); the header's alarm badge polls. The live parts are
// static/live.js, the recalibration page static/job.js.
(() => {
  "use strict";
  const { api, flash } = window.multicalApi;  // static/api.js

  function formBody(form) {
    const body = {};
    for (const el of form.elements) {
      if (!el.name || el.type === "submit" || el.type === "button") continue;
      if (el.type === "checkbox") body[el.name] = el.checked;
      else if (el.value === "") continue;
      else if (el.type === "number" || el.dataset.type === "int") body[el.name] = Number(el.value);
      else if (el.dataset.type === "json") {
        try { body[el.name] = JSON.parse(el.value); } catch (e) { body[el.name] = el.value; }  // the API names the field
      }
      else body[el.name] = el.value;
    }
    return body;
  }

  async function run(el, body) {
    const spec = el.dataset.api;
    const cut = spec.indexOf(" ");
    const method = spec.slice(0, cut);
    const url = spec.slice(cut + 1).replace(/\{(\w+)\}/g, (_, k) => {
      const v = body[k];
      delete body[k];
      return encodeURIComponent(v);
    });
    if (el.dataset.confirm && !window.confirm(el.dataset.confirm)) return;
    el.setAttribute("aria-busy", "true");
    try {
      const out = await api(method, url, method === "DELETE" ? undefined : body);
      if (el.dataset.redirect) location.href = el.dataset.redirect.replace("{id}", out.id);
      else if (el.hasAttribute("data-show-token")) {
        const what = el.dataset.showToken || "Token for the gateway";  // data-show-token="..."
        document.getElementById("token-secret").textContent =
          `${what} (copy it now, it is shown only once): ${out.token}`;
      } else if (el.hasAttribute("data-reload")) location.reload();
      else {
        flash(el.dataset.done || "The change is saved.", "ok");
        const input = el.dataset.with && document.querySelector(el.dataset.with);
        if (input) input.value = "";
        if (window.multicalLive) window.multicalLive.refresh();
      }
    } catch (e) {
      flash(e.message);
    } finally {
      el.removeAttribute("aria-busy");
    }
  }

  document.addEventListener("submit", async (ev) => {
    const form = ev.target;
    if (form.id === "login-form") {
      ev.preventDefault();
      try {
        await api("POST", "/api/v1/auth/login", formBody(form));
        const next = new URL(form.dataset.next || "/", location.origin);  // as the browser reads it
        location.href = next.origin === location.origin ? next.pathname + next.search + next.hash : "/";
      } catch (e) { flash(e.detail || e.message); }  // a person, not a field name
      return;
    }
    if (!form.dataset.api) return;
    ev.preventDefault();
    run(form, formBody(form));
  });

  document.addEventListener("click", async (ev) => {
    const button = ev.target.closest("button");
    if (!button) return;
    if (button.hasAttribute("data-logout")) {
      try { await api("POST", "/api/v1/auth/logout"); } catch (e) { /* gone already */ }
      location.href = "/login";
    } else if (button.dataset.diff) {
      showDiff(button.dataset.diff, button.dataset.against);
    } else if (button.dataset.api && button.type === "button") {
      ev.preventDefault();
      const body = button.dataset.body ? JSON.parse(button.dataset.body) : {};
      const withInput = button.dataset.with && document.querySelector(button.dataset.with);
      if (withInput && withInput.value.trim()) body[button.dataset.field || "comment"] = withInput.value.trim();
      else if (button.dataset.needComment) {
        flash(button.dataset.needComment);
        if (withInput) withInput.focus();
        return;
      }
      run(button, body);
    }
  });

  async function showDiff(versionId, against) {
    const box = document.getElementById("diff");
    try {
      const d = await api("GET", `/api/v1/parameter-versions/${versionId}/diff?against=${against}`);
      const cols = ["theta_deg", "d_mm", "a_mm", "alpha_deg", "beta_deg"];
      const head = ["joint", ...cols].map((c) => `<th scope="col">${c.replace("_", " (")}${c === "joint" ? "" : ")"}</th>`).join("");
      const rows = d.rows.map((r) => `<tr><td>${r.joint}</td>${cols.map((c) => `<td class="num">${r[c].toFixed(4)}</td>`).join("")}</tr>`).join("");
      box.innerHTML = `<h3>${d.other} minus ${d.base}</h3><p class="small">largest length change ${d.max_abs_length_mm.toFixed(4)} mm, largest angle change ${d.max_abs_angle_deg.toFixed(4)} deg</p><div class="table-wrap"><table class="compact"><thead><tr>${head}</tr></thead><tbody>${rows}</tbody></table></div>`;
    } catch (e) { flash(e.message); }
  }

  // --- the header's alarm badge ----------------------------------------------------------
  function every(seconds, fn) {
    let stopped = false;
    const tick = async () => {
      if (stopped) return;
      try { if ((await fn()) === false) { stopped = true; return; } } catch (e) {
        if (e.status === 404 || e.status === 401) { stopped = true; return; }
      }
      setTimeout(tick, seconds * 1000);
    };
    tick();
  }

  const badge = document.querySelector("[data-poll-alarms]");
  if (badge) {
    every(5, async () => {
      const page = await api("GET", badge.dataset.pollAlarms);
      badge.textContent = page.total ? String(page.total) : "";
      badge.title = `${page.total} open alarms`;
    });
  }
})();
