// The dashboard's one way to the REST API, shared by app.js and job.js (loaded before them):
// every call carries the session's CSRF token (X-CSRF-Token, from the readable multical_csrf
// cookie); an error answer throws with the API's sentence (and the field it names).
// window.multicalApi = { api(method, url, body?), flash(message, kind = "error"), csrf() }.
// Forms may also use (generic, for app.js's form bodies):
// - data-flash="ID" on a form: its call's error shows in #ID next to it, in words: the label
//   of the field the API names (an element's data-label, else its <label>), the sentence, the
//   field; other messages keep to the page's #flash;
// - <input type=file data-file="SELECTOR" data-file-fields='{"ext": "field", ...}'>: the chosen
//   file's text goes into the (hidden) element SELECTOR, sent as the field its extension names
//   (a .json file's text as JSON); the form's submit buttons wait while it is read;
// - <optgroup data-name="field" data-type="int">: the select sends its value as the chosen
//   option's group's field (one select offering e.g. presets or stored models).
(() => {
  "use strict";
  let caller = null;  // the data-flash form whose submission makes the next call
  let box = null;  // where the next flash goes, when not #flash
  const csrf = () => {
    const c = document.cookie.split("; ").find((x) => x.startsWith("multical_csrf="));
    return c ? decodeURIComponent(c.slice("multical_csrf=".length)) : "";
  };

  async function api(method, url, body) {
    const form = caller;
    caller = null;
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
      const words = fieldWords(data && data.field);
      const err = new Error(sentence(words ? `${words}: ${detail}` : detail));
      err.status = r.status;
      err.detail = detail;
      err.field = data && data.field;
      if (form) {
        box = document.getElementById(form.dataset.flash);
        if (err.field) err.message = inWords(form, err.field, detail);
      }
      throw err;
    }
    return data;
  }

  // a request field in words: "body.warning_level_mm" -> "Warning level (mm)"; "" for the
  // path, a header or a cookie (the page's own item, the login: the sentence says it)
  function fieldWords(field) {
    const m = /^(?:body|query)\.([A-Za-z0-9_]+)/.exec(field || "");
    if (!m) return "";
    const name = m[1].replace(/_(mm|deg|s)$/, " ($1)").replace(/_/g, " ");
    return name.charAt(0).toUpperCase() + name.slice(1);
  }

  // the page's message line (#flash, role=alert): errors by default, kind "ok" for feedback
  function flash(message, kind = "error") {
    const near = box;
    box = null;
    const el = near || document.getElementById("flash");
    if (!el) return;
    el.classList.remove("error", "ok");
    el.classList.add(kind);
    el.textContent = message;
  }

  function labelOf(el, otherwise) {
    return el.dataset.label || (el.labels && el.labels[0] ? el.labels[0].textContent.trim() : otherwise);
  }

  // "body.robot_file.mdh" -> "Robot file ur5e.json, at mdh: <sentence>." (a sentence for a
  // person: the form's label, not the request's field path)
  function inWords(form, field, detail) {
    const m = /^body\.([A-Za-z0-9_]+)\.?(.*)$/.exec(field);
    const el = m && form.elements.namedItem(m[1]);
    const said = detail.startsWith(`${field}: `) ? detail.slice(field.length + 2) : detail;
    if (!el || !el.dataset) return sentence(said);
    return sentence(`${labelOf(el, m[1])}${m[2] ? `, at ${m[2]}` : ""}: ${said}`);
  }

  function sentence(text) {
    const t = String(text).trim();
    return /[.!?]$/.test(t) ? t : `${t}.`;
  }

  document.addEventListener("submit", (ev) => {  // capture: before app.js posts the form
    const form = ev.target;
    if (!form.dataset || !form.dataset.flash) return;
    caller = form;
    setTimeout(() => { if (caller === form) caller = null; }, 0);  // only this submission's call
    const own = document.getElementById(form.dataset.flash);
    if (own) own.textContent = "";
  }, true);

  document.addEventListener("change", async (ev) => {
    const el = ev.target;
    if (el.tagName === "SELECT") { groupName(el); return; }
    if (el.type !== "file" || !el.dataset.file) return;
    const target = document.querySelector(el.dataset.file);
    const fields = JSON.parse(el.dataset.fileFields || "{}");
    const file = el.files && el.files[0];
    target.removeAttribute("name");
    target.value = "";
    if (!file) return;
    const ext = file.name.includes(".") ? file.name.split(".").pop().toLowerCase() : "";
    const near = () => {
      box = el.form && el.form.dataset.flash ? document.getElementById(el.form.dataset.flash) : null;
    };
    if (!fields[ext]) {
      near();
      flash(`${labelOf(el, el.id)}: ${file.name} is not a ${Object.keys(fields).map((e) => `.${e}`).join(", ")} file`);
      return;
    }
    const buttons = el.form ? [...el.form.querySelectorAll("button[type=submit]")] : [];
    for (const b of buttons) { b.disabled = true; b.setAttribute("aria-busy", "true"); }
    try {
      target.value = await file.text();
      target.name = fields[ext];
      if (ext === "json") target.dataset.type = "json"; else delete target.dataset.type;
      target.dataset.label = `${labelOf(el, el.id)} ${file.name}`;
    } catch (e) {
      near();
      flash(`${labelOf(el, el.id)}: ${file.name} could not be read (${e.message})`);
    } finally {
      for (const b of buttons) { b.disabled = false; b.removeAttribute("aria-busy"); }
    }
  });

  function groupName(select) {
    const group = select.selectedOptions[0] && select.selectedOptions[0].closest("optgroup[data-name]");
    if (!group) return;
    select.name = group.dataset.name;
    if (group.dataset.type) select.dataset.type = group.dataset.type; else delete select.dataset.type;
  }
  for (const s of document.querySelectorAll("select")) groupName(s);  // a restored choice

  window.multicalApi = { api, flash, csrf };
})();
