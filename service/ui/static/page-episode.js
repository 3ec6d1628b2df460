// One episode: metadata, flags, review, its streams over time, dimensions, what was scored.
import { api, canAdmin, canReview, metric, reasonLine, reasons } from "./api.js";
import { seriesChart } from "./charts.js";
import { badge, banner, fmt, h, pct, table, when } from "./dom.js";
import { filmstrips } from "./filmstrip.js";
import { pressButtons, reviewButtons, reviewKeys } from "./review.js";

async function download(ep) {
  const res = await api(ep.links.mcap, { raw: true });
  const url = URL.createObjectURL(await res.blob());
  const a = h("a", { href: url, download: `${ep.id}.mcap` });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

export function streamCharts(series, onHover = null) {
  const out = [];
  const draw = [];
  for (const role of ["action", "observation"]) {
    const st = series.streams[role];
    if (!st) continue;
    const el = h("div", { class: "chart", id: `chart-${role}`, "data-role": role });
    const note =
      st.steps === 0
        ? "no message on this topic"
        : `${fmt(st.steps)} steps${st.downsampled ? `, drawn as ${st.t.length} points (each bucket's min and max)` : ""}; ` +
          `${st.gaps.length} gaps (grey), ${st.hotspots.length} jerk hot spots (orange), ${st.nonfinite.length} NaN/Inf steps (red)`;
    out.push(
      h(
        "div",
        { class: "card" },
        h("div", { class: "title" }, `${role} — ${st.topic}`),
        el,
        h("div", { class: "legend-note" }, note),
      ),
    );
    if (st.steps) draw.push(() => seriesChart(el, st, role, role === "action" ? onHover : null));
  }
  requestAnimationFrame(() => {
    for (const f of draw) f();
  });
  return out;
}

export async function episodePage(id) {
  const enc = encodeURIComponent(id);
  const [ep, hist, edits] = await Promise.all([
    api(`/episodes/${enc}`),
    api(`/episodes/${enc}/reviews`),
    api(`/episodes/${enc}/edits`),
    reasons(),
  ]);
  let series = null;
  let seriesError = null;
  if (ep.status === "scored" || ep.status === "failed") {
    try {
      series = await api(`/episodes/${enc}/series`);
    } catch (err) {
      seriesError = err.message;
    }
  }
  const histBody = h("tbody", { id: "review-history" });
  const verdictEl = h("span", { id: "verdict" });
  const showHistory = (rows) => {
    histBody.replaceChildren(
      ...(rows.length
        ? rows
            .slice()
            .reverse()
            .map((r) =>
              h(
                "tr",
                {},
                h("td", {}, when(r.created_at)),
                h("td", {}, badge(r.verdict, r.verdict)),
                h("td", {}, r.previous || "—"),
                h("td", { title: `key ${r.reviewer}` }, r.reviewer_name || r.reviewer),
                h("td", { class: "note" }, r.note || ""),
              ),
            )
        : [h("tr", {}, h("td", { colspan: 5, class: "muted" }, "Not reviewed yet."))]),
    );
    const latest = rows.length ? rows[rows.length - 1].verdict : null;
    verdictEl.replaceChildren(latest ? badge(latest, latest) : h("span", { class: "muted" }, "none"));
  };
  showHistory(hist);
  const refresh = async () => showHistory(await api(`/episodes/${enc}/reviews`));
  const meta = h(
    "dl",
    { class: "kv", id: "meta" },
    ...[
      ["Dataset", h("a", { href: `#/datasets/${encodeURIComponent(ep.dataset)}` }, ep.dataset)],
      ["Task", ep.task || "—"],
      ["Embodiment", ep.embodiment || "—"],
      ["Success", ep.success === null ? "unknown" : String(ep.success)],
      ["Robot", ep.robot_id || "—"],
      ["Operator", ep.operator || "—"],
      ["Status", ep.status],
      ["Error", ep.error || "—"],
      ["Size", `${fmt(ep.size_bytes)} bytes`],
      ["sha256", ep.sha256],
      ["Uploaded", when(ep.created_at)],
      ["Scored", when(ep.scored_at)],
      ["Quality", fmt(metric(ep, "quality"))],
      ["Length", fmt(metric(ep, "length"))],
      ["Jerk", fmt(metric(ep, "jerk"))],
      ["Keep range", ep.keep_range ? `steps ${ep.keep_range[0]}–${ep.keep_range[1]}` : "—"],
      ...Object.entries(ep.extra || {}).map(([k, v]) => [k, typeof v === "string" ? v : JSON.stringify(v)]),
    ].map(([k, v]) => [h("dt", {}, k), h("dd", {}, v)]),
  );
  const dims = (ep.actions || []).map((d) =>
    h(
      "tr",
      {},
      h("td", {}, d.name || `dim ${d.dim}`),
      ...["min", "max", "mean", "std"].map((k) => h("td", { class: "num" }, fmt(d[k]))),
      h("td", { class: "num" }, pct(d.utilisation)),
    ),
  );
  reviewKeys(pressButtons);
  const duration = series?.streams?.action?.t?.length ? series.streams.action.t.at(-1) : 0;
  const cams = filmstrips(ep, duration);
  let hoverTimer = null;
  const onHover = (t) => {
    clearTimeout(hoverTimer);
    hoverTimer = setTimeout(() => cams.show(t), 120); // one request per resting pointer
  };
  return [
    h("h1", {}, "Episode ", h("code", {}, ep.id)),
    h(
      "div",
      { class: "controls" },
      h(
        "button",
        {
          type: "button",
          id: "download",
          onclick: () => download(ep),
          title: "The stored MCAP, byte for byte; it opens in Foxglove",
        },
        "Download MCAP",
      ),
      h("span", {}, "Verdict: ", verdictEl),
    ),
    h(
      "div",
      { class: "grid" },
      h("div", { class: "card" }, h("h2", {}, "Metadata"), meta),
      h(
        "div",
        { class: "card", id: "flags" },
        h("h2", {}, "Flags"),
        ep.flags.length ? ep.flags.map(reasonLine) : h("p", { class: "muted" }, "No flag."),
        h("h2", {}, "Review"),
        reviewButtons(ep.id, refresh),
        h("div", { class: "scroll" }, table(["When", "Verdict", "Previous", "Reviewer", "Note"], histBody)),
      ),
    ),
    labelsCard(ep, edits),
    seriesError ? h("div", { class: "card" }, `Streams cannot be shown: ${seriesError}`) : null,
    series ? streamCharts(series, cams.cards.length ? onHover : null) : null,
    cams.cards.length ? cams.cards : null,
    series?.missing.length ? h("p", { class: "muted" }, `Mapped but empty: ${series.missing.join(", ")}`) : null,
    dims.length
      ? h(
          "div",
          { class: "card" },
          h("h2", {}, "Action dimensions"),
          table(["", ...["min", "max", "mean", "std", "utilisation"].map((l) => ({ label: l, num: 1 }))], dims),
        )
      : null,
    decodingCard(ep.decoding),
  ];
}

// What was scored: per role, the topic and field (with topics joined onto it and the clock
// its steps were timed by, where not log time), the rule that made vectors of its messages,
// the clock fields left out and notes on dimensions that look like clocks or counters.
function decodingCard(decoding) {
  const roles = Object.entries(decoding || {});
  if (!roles.length) return null;
  const rows = roles.map(([role, d]) =>
    h(
      "tr",
      {},
      h("td", {}, role),
      h(
        "td",
        {},
        h("code", {}, d.topic || "—"),
        d.field ? ` · ${d.field}` : "",
        ...(d.joined || []).map((j) => h("div", { class: "note" }, "+ ", h("code", {}, j.topic), " (joined)")),
        d.clock && d.clock !== "log_time" ? h("div", { class: "note" }, `timed by ${d.clock}`) : "",
      ),
      h("td", {}, d.rule || "—"),
      h("td", {}, (d.names || []).length ? `${d.names.length}` : "—"),
      h("td", {}, (d.skipped || []).join(", ") || "—"),
      h("td", {}, (d.notes || []).join("; ") || "—"),
    ),
  );
  return h(
    "div",
    { class: "card", id: "decoding" },
    h("h2", {}, "What was scored"),
    table(["Role", "Topic", "Rule", "Dims", "Clock fields left out", "Notes"], rows),
  );
}

const LABELS = [
  ["dataset", "Dataset"],
  ["task", "Task"],
  ["success", "Success"],
  ["embodiment", "Embodiment"],
  ["robot_id", "Robot"],
  ["operator", "Operator"],
];

const shown = (v) => (v === null || v === undefined ? "—" : typeof v === "object" ? JSON.stringify(v) : String(v));

// Correcting labels (curators and admins), the record of every change, and deletion (admins).
function labelsCard(ep, edits) {
  const rows = edits
    .slice()
    .reverse()
    .map((e) =>
      h(
        "tr",
        {},
        h("td", {}, when(e.created_at)),
        h("td", {}, e.field),
        h("td", { class: "note" }, e.field === "deleted" ? "" : shown(e.previous)),
        h("td", { class: "note" }, shown(e.value)),
        h("td", { title: `key ${e.editor}` }, e.editor_name || e.editor),
        h("td", { class: "note" }, e.note),
      ),
    );
  const history = rows.length
    ? h("div", { class: "scroll" }, table(["When", "Label", "From", "To", "By", "Why"], rows, { id: "edit-history" }))
    : h("p", { class: "muted" }, "No label was changed since upload.");
  const card = h("div", { class: "card", id: "labels" }, h("h2", {}, "Labels and their history"));
  if (canReview()) {
    const inputs = {};
    const fields = LABELS.map(([name, label]) => {
      let input;
      if (name === "success") {
        const now = ep.success === null ? "" : String(ep.success);
        input = h(
          "select",
          { id: `edit-${name}` },
          [
            ["", "unknown"],
            ["true", "true"],
            ["false", "false"],
          ].map(([v, t]) => h("option", { value: v, selected: v === now }, t)),
        );
      } else {
        input = h("input", { type: "text", id: `edit-${name}`, value: ep[name] ?? "", size: 24 });
      }
      inputs[name] = input;
      return h("label", {}, label, input);
    });
    const note = h("input", { type: "text", id: "edit-note", placeholder: "why (kept with the change)", size: 40 });
    const save = async () => {
      const body = {};
      for (const [name] of LABELS) {
        const raw = inputs[name].value;
        const value =
          name === "success" ? (raw === "" ? null : raw === "true") : name === "operator" && raw === "" ? null : raw;
        const before = name === "operator" ? ep.operator || null : ep[name];
        if (value !== before) body[name] = value;
      }
      if (!Object.keys(body).length) {
        banner("Nothing to change.", "info");
        return;
      }
      await api(`/episodes/${encodeURIComponent(ep.id)}`, { method: "PATCH", body: { ...body, note: note.value } });
      banner(`Changed ${Object.keys(body).join(", ")}.`, "info");
      window.dispatchEvent(new HashChangeEvent("hashchange"));
    };
    card.append(
      h(
        "form",
        { class: "inline", id: "edit-labels" },
        fields,
        note,
        h("button", { type: "button", class: "primary", id: "edit-save", onclick: save }, "Save labels"),
      ),
      h("p", { class: "muted" }, "A new dataset, task or success re-scores the episode under that dataset's policy."),
    );
  }
  card.append(history);
  if (canAdmin()) {
    card.append(
      h(
        "button",
        {
          type: "button",
          class: "drop",
          id: "delete-episode",
          onclick: async () => {
            const why = prompt("Delete this episode and its file? Say why (kept in the audit trail):", "");
            if (why === null) return;
            const r = await api(`/episodes/${encodeURIComponent(ep.id)}?note=${encodeURIComponent(why)}`, {
              method: "DELETE",
            });
            banner(`Deleted ${ep.id}${r.blob_removed ? " and its file" : ""}.`, "info");
            location.hash = `#/datasets/${encodeURIComponent(ep.dataset)}`;
          },
        },
        "Delete episode…",
      ),
    );
  }
  return card;
}
