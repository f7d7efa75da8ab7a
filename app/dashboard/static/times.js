// Times in the browser's zone (or the zone the user pinned: localStorage "multical.tz"), to the
// second, with the ISO form and its zone on hover. The server writes UTC into <time datetime>
// and the trend's tick labels (data-ts, data-fmt); this rewrites them in place.
(() => {
  "use strict";
  const KEY = "multical.tz";
  const browserZone = Intl.DateTimeFormat().resolvedOptions().timeZone;
  const zone = () => localStorage.getItem(KEY) || browserZone;

  function parts(d, tz, opts) {
    const out = {};
    for (const p of new Intl.DateTimeFormat("en-GB", { timeZone: tz, hourCycle: "h23", ...opts })
      .formatToParts(d)) out[p.type] = p.value;
    return out;
  }

  function offset(d, tz) {  // "+01:00"
    const p = parts(d, tz, { year: "numeric", month: "2-digit", day: "2-digit",
      hour: "2-digit", minute: "2-digit", second: "2-digit" });
    const asUtc = Date.UTC(+p.year, +p.month - 1, +p.day, +p.hour, +p.minute, +p.second);
    const mins = Math.round((asUtc - Math.floor(d.getTime() / 1000) * 1000) / 60000);
    const sign = mins < 0 ? "-" : "+";
    const a = Math.abs(mins);
    return `${sign}${String(Math.floor(a / 60)).padStart(2, "0")}:${String(a % 60).padStart(2, "0")}`;
  }

  function full(d, tz) {
    const p = parts(d, tz, { year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit",
      minute: "2-digit", second: "2-digit", timeZoneName: "short" });
    return { text: `${p.year}-${p.month}-${p.day} ${p.hour}:${p.minute}:${p.second} ${p.timeZoneName}`,
      iso: `${p.year}-${p.month}-${p.day}T${p.hour}:${p.minute}:${p.second}${offset(d, tz)} (${tz})` };
  }

  const MONTHS = ["Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec"];
  function strftime(d, tz, fmt) {  // the subset svg.py uses: %H %M %d %b %Y
    const p = parts(d, tz, { year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit",
      minute: "2-digit" });
    return fmt.replace(/%([HMdbY])/g, (_, c) => ({ H: p.hour, M: p.minute, d: p.day,
      b: MONTHS[+p.month - 1], Y: p.year })[c]);
  }

  function render(root = document) {
    const tz = zone();
    for (const el of root.querySelectorAll("time[datetime]")) {
      const f = full(new Date(el.getAttribute("datetime")), tz);
      el.textContent = f.text;
      el.title = f.iso;
    }
    for (const el of root.querySelectorAll("svg text[data-ts]")) {
      el.textContent = strftime(new Date(el.dataset.ts), tz, el.dataset.fmt);
    }
    for (const el of root.querySelectorAll("svg title[data-ts]")) {  // the trend's tooltips
      const f = full(new Date(el.dataset.ts), tz);
      el.textContent = `${el.dataset.pre || ""}${f.text}${el.dataset.post || ""}`;
    }
    const note = document.getElementById("tz-note");
    if (note) note.textContent = `times in ${tz}`;
  }

  function pinner() {
    const sel = document.getElementById("tz-pin");
    if (!sel) return;
    const zones = Intl.supportedValuesOf ? Intl.supportedValuesOf("timeZone") : ["UTC"];
    const add = (value, label) => {
      const o = document.createElement("option");
      o.value = value; o.textContent = label;
      sel.appendChild(o);
    };
    add("", `browser (${browserZone})`);
    for (const z of ["UTC", ...zones.filter((z) => z !== "UTC")]) add(z, z);
    sel.value = localStorage.getItem(KEY) || "";
    sel.addEventListener("change", () => {
      if (sel.value) localStorage.setItem(KEY, sel.value); else localStorage.removeItem(KEY);
      render();
    });
  }

  window.multicalTimes = { render };
  pinner();
  render();
})();
