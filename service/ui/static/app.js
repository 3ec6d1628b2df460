// The Winnow curator UI: a hash-routed page over the public API. No build step, no framework.
// Every element is built with textContent (never innerHTML), so no data can become markup.
"use strict";

const KEY = "winnow.key";
const state = { me: null, reasons: {}, cleanup: [] };

// ---------- DOM and formatting helpers ----------

function h(tag, attrs, ...children) {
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

function fmt(x, digits = 3) {
  if (x === null || x === undefined) return "—";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e15) return x.toLocaleString("en-US");
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return x.toExponential(2);
  return x.toFixed(digits);
}
const pct = (x) => (x === null || x === undefined ? "—" : `${(100 * x).toFixed(1)} %`);
const short = (id) => id.slice(0, 8) + "…" + id.slice(-4);
const when = (iso) => (iso ? new Date(iso).toLocaleString() : "—");

function badge(text, kind, title) {
  return h("span", { class: `badge ${kind || ""}`, title }, text);
}

function banner(message, kind) {
  const b = document.getElementById("banner");
  b.replaceChildren(message ? message : "");
  b.className = kind || "";
  b.hidden = !message;
}

function table(head, rows, opts = {}) {
  return h("table", { id: opts.id },
    h("thead", {}, h("tr", {}, head.map((c) => h("th", { class: c.num ? "num" : "" }, c.label ?? c)))),
    h("tbody", {}, rows));
}

function canReview() {
  return !!state.me && state.me.permissions.includes("review");
}

// ---------- API ----------

class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${sessionStorage.getItem(KEY) || ""}` };
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, {
    method: options.method || "GET",
    headers,
    body: options.body === undefined ? undefined : JSON.stringify(options.body),
    signal: options.signal,
  });
  if (!res.ok) {
    let code = "http_" + res.status;
    let message = res.statusText;
    try {
      const err = (await res.json()).error;
      if (err) ({ code, message } = err);
    } catch (_) { /* not JSON */ }
    if (res.status === 401 && !options.quiet) {
      sessionStorage.removeItem(KEY);
      state.me = null;
      location.hash = "#/login?next=" + encodeURIComponent(location.hash || "#/datasets");
    }
    throw new ApiError(res.status, code, message);
  }
  return options.raw ? res : res.json();
}

const qs = (params) => {
  const p = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== "" && v !== null && v !== undefined) p.set(k, v);
  const s = p.toString();
  return s ? "?" + s : "";
};

// A server-sent event stream read with fetch, since EventSource cannot send the API key.
function listen(onEvent) {
  const ctl = new AbortController();
  (async () => {
    try {
      const res = await api("/events", { raw: true, signal: ctl.signal, quiet: true });
      const reader = res.body.getReader();
      const decoder = new TextDecoder();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += decoder.decode(value, { stream: true });
        let cut;
        while ((cut = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, cut);
          buf = buf.slice(cut + 2);
          const ev = { kind: "message", data: "" };
          for (const line of block.split("\n")) {
            if (line.startsWith("event: ")) ev.kind = line.slice(7);
            else if (line.startsWith("data: ")) ev.data += line.slice(6);
          }
          if (ev.data) onEvent(ev.kind, JSON.parse(ev.data));
        }
      }
    } catch (_) { /* aborted on navigation, or the stream closed */ }
  })();
  state.cleanup.push(() => ctl.abort());
}

async function reasons() {
  if (!Object.keys(state.reasons).length) state.reasons = await api("/flags/reasons");
  return state.reasons;
}

function reasonLine(flag) {
  const why = state.reasons[flag.reason] || "";
  return h("div", { class: "reason" },
    badge(flag.reason, "flag", why), " ",
    flag.value !== null ? h("span", {}, `value ${fmt(flag.value)}`) : null,
    flag.threshold !== null ? h("span", {}, ` vs threshold ${fmt(flag.threshold)}`) : null,
    flag.detail ? h("span", { class: "muted" }, ` — ${flag.detail}`) : null,
    h("div", { class: "why" }, why));
}

function metric(ep, name) {
  const m = ep.metrics[name];
  return m ? m.value : null;
}

// ---------- pages ----------

async function loginPage(params) {
  const input = h("input", { type: "password", id: "api-key", autocomplete: "off", size: 60,
    placeholder: "wn_…", required: true });
  const form = h("form", { class: "inline", id: "login" },
    h("label", {}, "API key", input),
    h("button", { class: "primary", type: "submit" }, "Sign in"));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    sessionStorage.setItem(KEY, input.value.trim());
    try {
      state.me = await api("/whoami", { quiet: true });
      banner("");
      location.hash = params.get("next") || "#/datasets";
    } catch (err) {
      sessionStorage.removeItem(KEY);
      banner(err.status === 401 ? "That key is not valid or was revoked." : err.message);
    }
  });
  return [
    h("h1", {}, "Sign in"),
    h("p", {}, "Enter a Winnow API key. It is kept for this browser session only and sent with each request; " +
      "the UI can do exactly what the key's role allows."),
    form,
  ];
}

async function datasetsPage() {
  const [list, summary] = await Promise.all([api("/datasets"), api("/flags/summary")]);
  const rows = list.map((d) => {
    const flags = summary[d.name] || {};
    return h("tr", { "data-dataset": d.name },
      h("td", {}, h("a", { href: `#/datasets/${encodeURIComponent(d.name)}` }, d.name)),
      h("td", { class: "num" }, fmt(d.episodes)),
      h("td", { class: "num" }, fmt(d.by_status.scored || 0)),
      h("td", { class: "num" }, fmt((d.by_status.queued || 0) + (d.by_status.scoring || 0))),
      h("td", { class: "num" }, fmt(d.by_status.failed || 0)),
      h("td", {}, Object.entries(flags).map(([r, n]) =>
        h("a", { href: `#/flagged${qs({ dataset: d.name, reason: r })}` },
          badge(`${r} ${n}`, "flag", state.reasons[r])))));
  });
  return [
    h("h1", {}, "Datasets"),
    list.length ? table(["Dataset", { label: "Episodes", num: 1 }, { label: "Scored", num: 1 },
      { label: "Waiting", num: 1 }, { label: "Failed", num: 1 }, "Flags"], rows, { id: "datasets" })
      : h("p", { class: "muted" }, "No episodes yet. Upload one with POST /episodes or `winnow demo`."),
  ];
}

async function datasetPage(name) {
  const enc = encodeURIComponent(name);
  const [rep, norm, checks] = await Promise.all([
    api(`/datasets/${enc}/report`), api(`/datasets/${enc}/normalization`),
    api(`/datasets/${enc}/spot-checks`),
  ]);
  const checkRows = Object.entries(rep.checks).map(([k, c]) => h("tr", {},
    h("td", {}, k), h("td", {}, badge(c.status, c.status)), h("td", { class: "num" }, fmt(c.value)),
    h("td", { class: "muted" }, c.rule)));
  const ln = rep.length || {};
  const stats = h("dl", { class: "kv" },
    h("dt", {}, "Episodes"), h("dd", {}, `${fmt(rep.episodes)} (${fmt(rep.scored)} scored, ${fmt(rep.failed)} failed, ${fmt(rep.flagged)} flagged)`),
    h("dt", {}, "Success rate"), h("dd", {}, `${pct(rep.success.rate)} of ${fmt(rep.success.known)} known (coverage ${pct(rep.success.coverage)})`),
    h("dt", {}, "Length"), h("dd", {}, rep.length ? `${fmt(ln.mean, 1)} ± ${fmt(ln.std, 1)} [${fmt(ln.min)}, ${fmt(ln.max)}]` : "—"),
    h("dt", {}, "Transitions"), h("dd", {}, fmt(rep.total_transitions)),
    h("dt", {}, "Jerk"), h("dd", {}, rep.jerk ? `mean ${fmt(rep.jerk.mean)}, max ${fmt(rep.jerk.max)}, ${rep.jerk.above_mean_plus_2sigma} above mean + 2σ` : "—"),
    h("dt", {}, "Diversity"), h("dd", {}, rep.diversity.mean !== null ? `pairwise ${fmt(rep.diversity.mean)} ± ${fmt(rep.diversity.std)}, ${rep.diversity.clusters} clusters (sample of ${rep.diversity.sample_size})` : "—"));
  const lengthChart = h("div", { class: "chart", id: "hist-length" });
  const jerkChart = h("div", { class: "chart", id: "hist-jerk" });
  const normRows = (norm.per_dim || []).map((d, i) => h("tr", {},
    h("td", {}, d.name || `dim ${i}`), ...["mean", "std", "min", "max", "q01", "q99"].map((k) =>
      h("td", { class: "num" }, fmt(d[k])))));
  const dimRows = rep.actions.per_dim.map((d) => h("tr", {},
    h("td", {}, d.name || `dim ${d.dim}`), h("td", { class: "num" }, fmt(d.mean)), h("td", { class: "num" }, fmt(d.std)),
    h("td", { class: "num" }, fmt(d.min)), h("td", { class: "num" }, fmt(d.max)),
    h("td", { class: "num" }, pct(d.utilisation))));
  const out = [
    h("h1", {}, `Dataset ${name}`),
    h("p", {}, h("a", { href: `#/flagged${qs({ dataset: name })}` }, "Flagged episodes of this dataset →")),
    h("div", { class: "grid" },
      h("div", { class: "card" }, h("h2", {}, "Basic statistics"), stats),
      h("div", { class: "card" }, h("h2", {}, "Quality checks"),
        table(["Check", "Status", { label: "Value", num: 1 }, "Rule"], checkRows, { id: "checks" }))),
    h("div", { class: "grid" },
      h("div", { class: "card" }, h("div", { class: "title" }, "Episode length (steps)"), lengthChart,
        h("div", { class: "legend-note" }, "Dashed red: mean ± 3σ, where length outliers are flagged.")),
      h("div", { class: "card" }, h("div", { class: "title" }, "Jerk (time-normalised, per s³; baseline episodes)"), jerkChart,
        h("div", { class: "legend-note" }, "Dashed red: mean ± 2σ; episodes beyond +2σ (each judged without itself) are jerk outliers."))),
    h("div", { class: "grid" },
      h("div", { class: "card" }, h("h2", {}, `Actions (${rep.actions.dims} dims over ${rep.actions.episodes} baseline episodes, utilisation: ${rep.actions.utilisation_basis})`),
        table(["", { label: "μ", num: 1 }, { label: "σ", num: 1 }, { label: "min", num: 1 },
          { label: "max", num: 1 }, { label: "utilisation", num: 1 }], dimRows)),
      h("div", { class: "card" }, h("h2", {}, "Normalisation statistics (scored, unflagged)"),
        h("p", { class: "muted" }, `${fmt(norm.episodes)} episodes, ${fmt(norm.steps)} steps; quantiles from ${fmt(norm.quantile_sample_rows)} sampled rows.`),
        table(["", ...["mean", "std", "min", "max", "q01", "q99"].map((l) => ({ label: l, num: 1 }))],
          normRows, { id: "normalization" }))),
  ];
  const checksCard = h("div", { class: "card", id: "spot-checks" }, h("h2", {}, "Spot checks"),
    checks.length ? table(["#", "Sample", "Reviewed", "Agreement", "Flag precision", "Flag recall"],
      checks.map((c) => h("tr", {},
        h("td", {}, h("a", { href: `#/spot-checks/${c.id}` }, `#${c.id}`)),
        h("td", {}, `${pct(c.fraction)} (seed ${c.seed})`), h("td", {}, `${c.reviewed} / ${c.total}`),
        h("td", {}, pct(c.agreement)), h("td", {}, pct(c.flag_precision)), h("td", {}, pct(c.flag_recall)))))
      : h("p", { class: "muted" }, "No spot check yet."));
  if (canReview()) {
    const fraction = h("input", { type: "number", step: "0.01", min: "0.01", max: "1", value: "0.05", id: "spot-fraction" });
    const seed = h("input", { type: "number", value: "0", id: "spot-seed" });
    checksCard.append(h("form", { class: "inline" },
      h("label", {}, "Fraction", fraction), h("label", {}, "Seed", seed),
      h("button", { type: "button", class: "primary", id: "start-spot-check", onclick: async () => {
        const c = await api(`/datasets/${enc}/spot-checks`, { method: "POST",
          body: { fraction: Number(fraction.value), seed: Number(seed.value) } });
        location.hash = `#/spot-checks/${c.id}`;
      } }, "Draw a spot-check sample")));
    const worst = h("input", { type: "number", step: "0.01", min: "0.01", max: "1", value: "0.1" });
    checksCard.append(h("form", { class: "inline" }, h("label", {}, "Worst fraction by quality", worst),
      h("button", { type: "button", onclick: async () => {
        if (!confirm(`Flag the worst ${pct(Number(worst.value))} of ${name} as worst_fraction?`)) return;
        const r = await api(`/datasets/${enc}/worst${qs({ fraction: worst.value })}`, { method: "POST" });
        banner(`${r.flagged} episodes flagged worst_fraction.`, "info");
      } }, "Flag them")));
  }
  out.push(checksCard);
  requestAnimationFrame(() => {
    if (rep.histograms.length) WinnowCharts.histogramChart(lengthChart, rep.histograms.length, "steps");
    else lengthChart.append(h("p", { class: "muted" }, "No scored episode."));
    if (rep.histograms.jerk) WinnowCharts.histogramChart(jerkChart, rep.histograms.jerk, "jerk");
    else jerkChart.append(h("p", { class: "muted" }, "No scored episode."));
  });
  return out;
}

function reviewButtons(episodeId, onDone) {
  if (!canReview()) return h("p", { class: "muted" }, `A ${state.me ? state.me.role : ""} key cannot review.`);
  const note = h("input", { type: "text", placeholder: "note (optional)", size: 40, id: "review-note" });
  const send = async (verdict) => {
    const r = await api(`/episodes/${encodeURIComponent(episodeId)}/review`, { method: "POST",
      body: { verdict, note: note.value } });
    note.value = "";
    await onDone(r);
  };
  return h("div", { class: "controls" },
    h("button", { class: "keep", id: "review-keep", type: "button", onclick: () => send("keep") }, "Keep (a)"),
    h("button", { class: "drop", id: "review-drop", type: "button", onclick: () => send("drop") }, "Drop (d)"),
    note);
}

function onKeys(handler) {
  const fn = (e) => {
    if (e.target instanceof HTMLInputElement || e.target instanceof HTMLTextAreaElement ||
      e.target instanceof HTMLSelectElement || e.ctrlKey || e.metaKey || e.altKey) return;
    handler(e);
  };
  document.addEventListener("keydown", fn);
  state.cleanup.push(() => document.removeEventListener("keydown", fn));
}

async function flaggedPage(params) {
  const [list, why] = await Promise.all([api("/datasets"), reasons()]);
  const filters = {
    dataset: params.get("dataset") || "", reason: params.get("reason") || "",
    sort: params.get("sort") || "quality", reviewed: params.get("reviewed") || "",
  };
  const pick = (id, label, options, value) => h("label", {}, label,
    h("select", { id, onchange: (e) => { filters[id] = e.target.value; location.hash = "#/flagged" + qs(filters); } },
      options.map(([v, text]) => h("option", { value: v, selected: v === value }, text))));
  const controls = h("form", { class: "inline", id: "filters" },
    pick("dataset", "Dataset", [["", "all"], ...list.map((d) => [d.name, d.name])], filters.dataset),
    pick("reason", "Reason", [["", "any"], ...Object.keys(why).map((r) => [r, r])], filters.reason),
    pick("sort", "Order", [["quality", "worst quality first"], ["jerk", "jerk, ascending"], ["created", "upload order"]], filters.sort),
    pick("reviewed", "Reviewed", [["", "all"], ["false", "not yet reviewed"], ["true", "reviewed"]], filters.reviewed));
  const explain = filters.reason
    ? h("div", { class: "card" }, badge(filters.reason, "flag"), " ", why[filters.reason] || "")
    : null;
  const tbody = h("tbody");
  const more = h("button", { type: "button", id: "more", hidden: true }, "Load more");
  const live = h("div", { class: "muted", id: "live" });
  const legend = h("div", { class: "card", id: "reason-legend", hidden: true });
  let cursor = null;
  let selected = -1;
  let fresh = 0;

  const rowsOf = () => [...tbody.querySelectorAll("tr[data-id]")];
  const select = (i) => {
    const rows = rowsOf();
    if (!rows.length) return;
    selected = Math.max(0, Math.min(rows.length - 1, i));
    rows.forEach((r, j) => r.classList.toggle("selected", j === selected));
    rows[selected].scrollIntoView({ block: "nearest" });
  };
  const verdictCell = (v) => (v ? badge(v, v) : h("span", { class: "muted" }, "—"));

  async function load() {
    const page = await api("/episodes" + qs({ flagged: "true", dataset: filters.dataset,
      reason: filters.reason, sort: filters.sort, reviewed: filters.reviewed, cursor, limit: 50 }));
    for (const ep of page.items) {
      const tr = h("tr", { "data-id": ep.id, tabindex: "-1" },
        h("td", {}, h("a", { href: `#/episodes/${ep.id}`, title: ep.id }, short(ep.id))),
        h("td", {}, ep.dataset), h("td", {}, ep.task || "—"),
        h("td", {}, ep.flags.map((f) => badge(f.reason, "flag", why[f.reason]))),
        h("td", { class: "num" }, fmt(metric(ep, "quality"))),
        h("td", { class: "verdict" }, verdictCell(ep.verdict)));
      tr.addEventListener("click", (e) => { if (!(e.target instanceof HTMLAnchorElement)) select(rowsOf().indexOf(tr)); });
      tr.addEventListener("dblclick", () => { location.hash = `#/episodes/${ep.id}`; });
      tbody.append(tr);
    }
    cursor = page.next_cursor;
    more.hidden = !cursor;
    if (selected < 0) select(0);
    if (!rowsOf().length) tbody.append(h("tr", {}, h("td", { colspan: 6, class: "muted" }, "Nothing flagged here.")));
    const seen = new Set([...tbody.querySelectorAll(".badge.flag")].map((b) => b.textContent));
    legend.replaceChildren(h("h2", {}, "What the reasons mean"), ...[...seen].sort().map((r) =>
      h("div", { class: "reason" }, badge(r, "flag"), " ", h("span", { class: "why" }, why[r] || ""))));
    legend.hidden = !seen.size;
  }
  more.addEventListener("click", load);

  async function review(verdict) {
    const rows = rowsOf();
    if (!canReview() || selected < 0 || !rows[selected]) return;
    const tr = rows[selected];
    await api(`/episodes/${encodeURIComponent(tr.dataset.id)}/review`, { method: "POST", body: { verdict, note: "" } });
    tr.querySelector("td.verdict").replaceChildren(verdictCell(verdict));
    select(selected + 1);
  }
  onKeys((e) => {
    if (e.key === "j" || e.key === "ArrowDown") { select(selected + 1); e.preventDefault(); }
    else if (e.key === "k" || e.key === "ArrowUp") { select(selected - 1); e.preventDefault(); }
    else if (e.key === "Enter" || e.key === "o") {
      const rows = rowsOf();
      if (rows[selected]) location.hash = `#/episodes/${rows[selected].dataset.id}`;
    } else if (e.key === "a") review("keep");
    else if (e.key === "d") review("drop");
  });
  listen((kind, ev) => {
    if (kind !== "flagged" || (filters.dataset && ev.dataset !== filters.dataset)) return;
    fresh += 1;
    live.replaceChildren(`${fresh} newly flagged since this page opened — `,
      h("a", { href: "#", onclick: (e) => { e.preventDefault(); route(); } }, "reload"));
  });
  await load();
  return [
    h("h1", {}, "Flagged episodes"),
    controls, explain, live,
    h("p", { class: "muted" }, "Keys: ", h("kbd", {}, "j"), "/", h("kbd", {}, "k"), " move, ",
      h("kbd", {}, "Enter"), " open, ", h("kbd", {}, "a"), " keep, ", h("kbd", {}, "d"),
      " drop. A verdict overrides the flags when mixing."),
    h("table", { id: "queue" }, h("thead", {}, h("tr", {}, ["Episode", "Dataset", "Task", "Reasons",
      "Quality", "Verdict"].map((c) => h("th", {}, c)))), tbody),
    more, legend,
  ];
}

async function download(ep) {
  const res = await api(ep.links.mcap, { raw: true });
  const url = URL.createObjectURL(await res.blob());
  const a = h("a", { href: url, download: `${ep.id}.mcap` });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

function streamCharts(series) {
  const out = [];
  const draw = [];
  for (const role of ["action", "observation"]) {
    const st = series.streams[role];
    if (!st) continue;
    const el = h("div", { class: "chart", id: `chart-${role}`, "data-role": role });
    const note = st.steps === 0 ? "no message on this topic"
      : `${fmt(st.steps)} steps${st.downsampled ? `, drawn as ${st.t.length} points (each bucket's min and max)` : ""}; ` +
        `${st.gaps.length} gaps (grey), ${st.hotspots.length} jerk hot spots (orange), ${st.nonfinite.length} NaN/Inf steps (red)`;
    out.push(h("div", { class: "card" }, h("div", { class: "title" }, `${role} — ${st.topic}`), el,
      h("div", { class: "legend-note" }, note)));
    if (st.steps) draw.push(() => WinnowCharts.seriesChart(el, st, role));
  }
  requestAnimationFrame(() => draw.forEach((f) => f()));
  return out;
}

async function episodePage(id) {
  const enc = encodeURIComponent(id);
  const [ep, hist] = await Promise.all([api(`/episodes/${enc}`), api(`/episodes/${enc}/reviews`), reasons()])
    .then(([e, r]) => [e, r]);
  let series = null;
  let seriesError = null;
  if (ep.status === "scored" || ep.status === "failed") {
    try { series = await api(`/episodes/${enc}/series`); } catch (err) { seriesError = err.message; }
  }
  const histBody = h("tbody", { id: "review-history" });
  const verdictEl = h("span", { id: "verdict" });
  const showHistory = (rows) => {
    histBody.replaceChildren(...(rows.length ? rows.slice().reverse().map((r) => h("tr", {},
      h("td", {}, when(r.created_at)), h("td", {}, badge(r.verdict, r.verdict)),
      h("td", {}, r.previous || "—"), h("td", {}, r.reviewer), h("td", {}, r.note || ""))) :
      [h("tr", {}, h("td", { colspan: 5, class: "muted" }, "Not reviewed yet."))]));
    const latest = rows.length ? rows[rows.length - 1].verdict : null;
    verdictEl.replaceChildren(latest ? badge(latest, latest) : h("span", { class: "muted" }, "none"));
  };
  showHistory(hist);
  const refresh = async () => showHistory(await api(`/episodes/${enc}/reviews`));
  const meta = h("dl", { class: "kv", id: "meta" },
    ...[["Dataset", h("a", { href: `#/datasets/${encodeURIComponent(ep.dataset)}` }, ep.dataset)],
      ["Task", ep.task || "—"], ["Embodiment", ep.embodiment || "—"],
      ["Success", ep.success === null ? "unknown" : String(ep.success)], ["Robot", ep.robot_id || "—"],
      ["Operator", ep.operator || "—"], ["Status", ep.status], ["Error", ep.error || "—"],
      ["Size", `${fmt(ep.size_bytes)} bytes`], ["sha256", ep.sha256], ["Uploaded", when(ep.created_at)],
      ["Scored", when(ep.scored_at)], ["Quality", fmt(metric(ep, "quality"))],
      ["Length", fmt(metric(ep, "length"))], ["Jerk", fmt(metric(ep, "jerk"))],
      ["Keep range", ep.keep_range ? `steps ${ep.keep_range[0]}–${ep.keep_range[1]}` : "—"],
      ...Object.entries(ep.extra || {}).map(([k, v]) => [k, typeof v === "string" ? v : JSON.stringify(v)])]
      .map(([k, v]) => [h("dt", {}, k), h("dd", {}, v)]));
  const dims = (ep.actions || []).map((d) => h("tr", {}, h("td", {}, d.name || `dim ${d.dim}`),
    ...["min", "max", "mean", "std"].map((k) => h("td", { class: "num" }, fmt(d[k]))),
    h("td", { class: "num" }, pct(d.utilisation))));
  onKeys((e) => {
    if (e.key === "a") document.getElementById("review-keep")?.click();
    else if (e.key === "d") document.getElementById("review-drop")?.click();
  });
  return [
    h("h1", {}, "Episode ", h("code", {}, ep.id)),
    h("div", { class: "controls" },
      h("button", { type: "button", id: "download", onclick: () => download(ep),
        title: "The stored MCAP, byte for byte; it opens in Foxglove" }, "Download MCAP"),
      h("span", {}, "Verdict: ", verdictEl)),
    h("div", { class: "grid" },
      h("div", { class: "card" }, h("h2", {}, "Metadata"), meta),
      h("div", { class: "card", id: "flags" }, h("h2", {}, "Flags"),
        ep.flags.length ? ep.flags.map(reasonLine) : h("p", { class: "muted" }, "No flag."),
        h("h2", {}, "Review"), reviewButtons(ep.id, refresh),
        table(["When", "Verdict", "Previous", "Reviewer", "Note"], histBody))),
    seriesError ? h("div", { class: "card" }, `Streams cannot be shown: ${seriesError}`) : null,
    series ? streamCharts(series) : null,
    series && series.missing.length ? h("p", { class: "muted" }, `Mapped but empty: ${series.missing.join(", ")}`) : null,
    dims.length ? h("div", { class: "card" }, h("h2", {}, "Action dimensions"),
      table(["", ...["min", "max", "mean", "std", "utilisation"].map((l) => ({ label: l, num: 1 }))], dims)) : null,
    decodingCard(ep.decoding),
  ];
}

// What was scored: per role, the topic and field, the rule that made vectors of its messages,
// the clock fields left out and notes on dimensions that look like clocks or counters.
function decodingCard(decoding) {
  const roles = Object.entries(decoding || {});
  if (!roles.length) return null;
  const rows = roles.map(([role, d]) => h("tr", {},
    h("td", {}, role), h("td", {}, h("code", {}, d.topic || "—"), d.field ? ` · ${d.field}` : ""),
    h("td", {}, d.rule || "—"), h("td", {}, (d.names || []).length ? `${d.names.length}` : "—"),
    h("td", {}, (d.skipped || []).join(", ") || "—"),
    h("td", {}, (d.notes || []).join("; ") || "—")));
  return h("div", { class: "card", id: "decoding" }, h("h2", {}, "What was scored"),
    table(["Role", "Topic", "Rule", "Dims", "Clock fields left out", "Notes"], rows));
}

async function spotCheckPage(id, params) {
  const c = await api(`/spot-checks/${encodeURIComponent(id)}`);
  await reasons();
  const done = c.total - c.remaining.length;
  const head = [
    h("h1", {}, `Spot check #${c.id} — ${c.dataset}`),
    h("p", {}, `${pct(c.fraction)} uniform sample (seed ${c.seed}): ${c.total} episodes. `,
      h("a", { href: `#/datasets/${encodeURIComponent(c.dataset)}` }, "dataset →")),
    h("div", { class: "card", id: "spot-status" },
      h("div", {}, `Reviewed ${c.reviewed} / ${c.total}`),
      h("div", { class: "progress" }, h("div", { style: `width:${(100 * done) / Math.max(1, c.total)}%` })),
      h("dl", { class: "kv" },
        h("dt", {}, "Agreement with the flags"), h("dd", {}, pct(c.agreement)),
        h("dt", {}, "Flag precision"), h("dd", {}, `${pct(c.flag_precision)} (of flagged episodes, the share you dropped)`),
        h("dt", {}, "Flag recall"), h("dd", {}, `${pct(c.flag_recall)} (of episodes you dropped, the share flagged)`),
        h("dt", {}, "Confusion"), h("dd", {}, Object.entries(c.confusion).map(([k, v]) => `${k} ${v}`).join(", ")))),
  ];
  const current = params.get("episode") || c.remaining[0];
  if (!current) return [...head, h("p", { id: "spot-done" }, "Every episode of this sample is reviewed.")];
  const ep = await api(`/episodes/${encodeURIComponent(current)}`);
  let series = null;
  try { series = await api(`/episodes/${encodeURIComponent(current)}/series?points=600`); } catch (_) { /* shown below */ }
  onKeys((e) => {
    if (e.key === "a") document.getElementById("review-keep")?.click();
    else if (e.key === "d") document.getElementById("review-drop")?.click();
  });
  return [
    ...head,
    h("h2", {}, `Episode ${c.total - c.remaining.length + 1} of ${c.total}: `,
      h("a", { href: `#/episodes/${ep.id}`, id: "spot-episode" }, ep.id)),
    h("div", { class: "card" }, h("p", {}, `task: ${ep.task || "—"} · quality ${fmt(metric(ep, "quality"))} · ` +
      `length ${fmt(metric(ep, "length"))} · success ${ep.success === null ? "unknown" : ep.success}`),
      ep.flags.length ? ep.flags.map(reasonLine) : h("p", { class: "muted" }, "No automatic flag."),
      reviewButtons(ep.id, async () => route())),
    series ? streamCharts(series) : h("p", { class: "muted" }, "Streams unavailable."),
  ];
}

async function mixingPage(params) {
  const temps = "0.05,0.1,0.2,0.3,0.5,0.75,1,1.5,2,3,5,10";
  const table0 = await api(`/mix/weights${qs({ T: temps })}`);
  const chart = h("div", { class: "chart", id: "weights-chart" });
  const keys = Object.keys(table0.temperatures).filter((k) => ["0.1", "0.5", "1", "2", "5"].includes(k))
    .sort((a, b) => Number(a) - Number(b));
  const names = Object.keys(table0.sizes);
  const weightRows = names.map((n) => h("tr", {}, h("td", {}, n), h("td", { class: "num" }, fmt(table0.sizes[n])),
    keys.map((k) => h("td", { class: "num" }, pct(table0.temperatures[k][n])))));
  const f = { strategy: params.get("strategy") || "temperature", T: params.get("T") || "0.5",
    n: params.get("n") || "20", seed: params.get("seed") || "0" };
  const strategy = h("select", { id: "mix-strategy" }, ["temperature", "uniform", "proportional",
    "task-balanced", "quality-weighted"].map((s) => h("option", { value: s, selected: s === f.strategy }, s)));
  const T = h("input", { id: "mix-T", value: f.T, size: 5 });
  const n = h("input", { id: "mix-n", type: "number", min: 1, max: 10000, value: f.n });
  const seed = h("input", { id: "mix-seed", type: "number", value: f.seed });
  const form = h("form", { class: "inline", id: "mix-form" },
    h("label", {}, "Strategy", strategy), h("label", {}, "T", T), h("label", {}, "Entries (n)", n),
    h("label", {}, "Seed", seed), h("button", { class: "primary", type: "submit" }, "Preview"));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    location.hash = "#/mixing" + qs({ strategy: strategy.value, T: T.value, n: n.value, seed: seed.value });
  });
  const preview = h("div", { id: "mix-preview" });
  if (params.has("n")) {
    const q = { strategy: f.strategy, n: f.n, seed: f.seed };
    if (f.strategy === "temperature") q.T = f.T;
    const m = await api(`/mix${qs(q)}`);
    preview.append(
      h("p", {}, "Manifest ", h("code", {}, m.id), ` — ${m.n} entries. Store it with POST /mixes to fetch it unchanged later.`),
      m.warnings.length ? h("div", { class: "card" }, m.warnings.map((w) => h("div", {}, badge("warning", "warn"), " ", typeof w === "string" ? w : JSON.stringify(w)))) : null,
      table(["Dataset", { label: "Weight", num: 1 }, { label: "Entries", num: 1 }, { label: "Eligible", num: 1 },
        "Excluded", { label: "Repeats", num: 1 }, { label: "Epochs", num: 1 }],
      Object.entries(m.datasets).map(([d, v]) => h("tr", {}, h("td", {}, d), h("td", { class: "num" }, pct(v.weight)),
        h("td", { class: "num" }, fmt(v.count)), h("td", { class: "num" }, fmt(v.eligible)),
        h("td", {}, Object.entries(v.excluded).map(([r, k]) => badge(`${r} ${k}`, "flag"))),
        h("td", { class: "num" }, fmt(v.repeats)), h("td", { class: "num" }, fmt(v.epochs, 2)))), { id: "mix-datasets" }),
      h("h2", {}, "First entries"),
      table(["Episode", "Dataset", "Task", "sha256"], m.entries.slice(0, 20).map((e) => h("tr", {},
        h("td", {}, h("a", { href: `#/episodes/${e.episode_id}` }, short(e.episode_id))), h("td", {}, e.dataset),
        h("td", {}, e.task || "—"), h("td", { class: "muted" }, e.sha256.slice(0, 16) + "…")))));
  }
  requestAnimationFrame(() => { if (names.length) WinnowCharts.weightsChart(chart, table0); });
  return [
    h("h1", {}, "Mixing"),
    h("div", { class: "card" }, h("h2", {}, "Weight versus temperature (eligible episodes)"),
      names.length ? chart : h("p", { class: "muted" }, "No eligible episode yet."),
      h("div", { class: "legend-note" }, "p_i ∝ n_i^(1/T): T = 1 is proportional to size, larger T flattens towards uniform, smaller T concentrates on the largest datasets.")),
    names.length ? table(["Dataset", { label: "Eligible", num: 1 }, ...keys.map((k) => ({ label: `T=${k}`, num: 1 }))], weightRows, { id: "weights-table" }) : null,
    h("h2", {}, "Manifest preview"), form, preview,
  ];
}

// ---------- router ----------

const ROUTES = [
  [/^login$/, (m, p) => loginPage(p), null],
  [/^datasets$/, () => datasetsPage(), "datasets"],
  [/^datasets\/(.+)$/, (m) => datasetPage(decodeURIComponent(m[1])), "datasets"],
  [/^flagged$/, (m, p) => flaggedPage(p), "flagged"],
  [/^episodes\/([^/]+)$/, (m) => episodePage(decodeURIComponent(m[1])), "flagged"],
  [/^spot-checks\/(\d+)$/, (m, p) => spotCheckPage(m[1], p), "datasets"],
  [/^mixing$/, (m, p) => mixingPage(p), "mixing"],
];

async function route() {
  state.cleanup.splice(0).forEach((f) => f());
  const raw = location.hash.replace(/^#\/?/, "") || "datasets";
  const [path, query] = raw.split("?", 2);
  const params = new URLSearchParams(query || "");
  const main = document.getElementById("main");
  if (path !== "login" && !sessionStorage.getItem(KEY)) {
    location.hash = "#/login?next=" + encodeURIComponent("#/" + raw);
    return;
  }
  try {
    if (path !== "login" && !state.me) state.me = await api("/whoami");
    if (path !== "login") await reasons();
  } catch (err) {
    if (err.status !== 401) banner(err.message);
    return;
  }
  document.getElementById("whoami").textContent = state.me ? `${state.me.name || state.me.id} (${state.me.role})` : "";
  document.getElementById("signout").hidden = !state.me;
  for (const [re, page, nav] of ROUTES) {
    const m = path.match(re);
    if (!m) continue;
    document.querySelectorAll("[data-nav]").forEach((a) => a.classList.toggle("active", a.dataset.nav === nav));
    main.dataset.page = "loading";
    try {
      const content = await page(m, params);
      banner("");
      main.replaceChildren(...[content].flat(Infinity).filter((c) => c));
      main.dataset.page = path.split("/")[0];
    } catch (err) {
      if (err.status === 401) return;
      main.replaceChildren(h("h1", {}, "Something went wrong"), h("p", {}, err.message));
      main.dataset.page = "error";
      banner(err.status === 403 ? `Your key's role cannot do this: ${err.message}` : err.message);
    }
    return;
  }
  main.replaceChildren(h("h1", {}, "Not found"), h("p", {}, h("a", { href: "#/datasets" }, "Datasets")));
}

window.addEventListener("hashchange", route);
window.addEventListener("unhandledrejection", (e) => {
  if (e.reason instanceof ApiError && e.reason.status !== 401) banner(e.reason.message);
});
document.addEventListener("DOMContentLoaded", () => {
  document.getElementById("signout").addEventListener("click", () => {
    sessionStorage.removeItem(KEY);
    state.me = null;
    location.hash = "#/login";
  });
  route();
});
