// DOM and formatting helpers. Every element is built with textContent (never innerHTML), so no
// data can become markup.

export function h(tag, attrs, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export function fmt(x, digits = 3) {
  if (x === null || x === undefined) return "—";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e15) return x.toLocaleString("en-US");
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return x.toExponential(2);
  return x.toFixed(digits);
}
export const pct = (x) => (x === null || x === undefined ? "—" : `${(100 * x).toFixed(1)} %`);
export const short = (id) => `${id.slice(0, 8)}…${id.slice(-4)}`;
export const when = (iso) => (iso ? new Date(iso).toLocaleString() : "—");

export function badge(text, kind, title) {
  return h("span", { class: `badge ${kind || ""}`, title }, text);
}

export function banner(message, kind) {
  const b = document.getElementById("banner");
  b.replaceChildren(message ? message : "");
  b.className = kind || "";
  b.hidden = !message;
}

export function table(head, rows, opts = {}) {
  return h(
    "table",
    { id: opts.id },
    h(
      "thead",
      {},
      h(
        "tr",
        {},
        head.map((c) => h("th", { class: c.num ? "num" : "" }, c.label ?? c)),
      ),
    ),
    // A tbody the caller keeps (to refill it later) is used as it is: a tbody nested in a
    // tbody would leave the rows out of the header's columns.
    rows instanceof HTMLTableSectionElement ? rows : h("tbody", {}, rows),
  );
}
