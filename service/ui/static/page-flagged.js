// The review queue: flagged episodes by default, or the unflagged ones (to spot-check what
// passed), the failed ones with their error, or all. Filters, keyboard review, selection with
// shift-click for bulk verdicts, and a live count of newly flagged episodes.
import { api, canReview, listen, metric, qs, reasons } from "./api.js";
import { badge, banner, fmt, h, short } from "./dom.js";
import { queueThumb } from "./filmstrip.js";
import { reviewKeys } from "./review.js";
import { route } from "./router.js";

export async function flaggedPage(params) {
  const [list, why] = await Promise.all([api("/datasets"), reasons()]);
  const filters = {
    show: params.get("show") || "flagged",
    dataset: params.get("dataset") || "",
    reason: params.get("reason") || "",
    sort: params.get("sort") || "quality",
    reviewed: params.get("reviewed") || "",
  };
  const pick = (id, label, options, value) =>
    h(
      "label",
      {},
      label,
      h(
        "select",
        {
          id,
          onchange: (e) => {
            filters[id] = e.target.value;
            location.hash = `#/flagged${qs(filters)}`;
          },
        },
        options.map(([v, text]) => h("option", { value: v, selected: v === value }, text)),
      ),
    );
  const controls = h(
    "form",
    { class: "inline", id: "filters" },
    pick(
      "show",
      "Show",
      [
        ["flagged", "flagged"],
        ["unflagged", "scored, not flagged"],
        ["failed", "failed to score"],
        ["all", "all episodes"],
      ],
      filters.show,
    ),
    pick("dataset", "Dataset", [["", "all"], ...list.map((d) => [d.name, d.name])], filters.dataset),
    pick("reason", "Reason", [["", "any"], ...Object.keys(why).map((r) => [r, r])], filters.reason),
    pick(
      "sort",
      "Order",
      [
        ["quality", "worst quality first"],
        ["jerk", "jerk, ascending"],
        ["created", "upload order"],
      ],
      filters.sort,
    ),
    pick(
      "reviewed",
      "Reviewed",
      [
        ["", "all"],
        ["false", "not yet reviewed"],
        ["true", "reviewed"],
      ],
      filters.reviewed,
    ),
  );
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
  let anchor = -1; // the last row checked without shift: a shift-click checks from here
  const failed = filters.show === "failed";
  // What the queue lists, as /episodes parameters and as a bulk filter (POST /episodes/bulk-review).
  const listing = {
    flagged: { flagged: "true" },
    unflagged: { flagged: "false", status: "scored" },
    failed: { status: "failed" },
    all: {},
  }[filters.show] || { flagged: "true" };
  const bulkFilter = () => {
    const f = {};
    if (filters.dataset) f.dataset = [filters.dataset];
    if (filters.reason) f.reason = [filters.reason];
    if (filters.reviewed) f.reviewed = filters.reviewed === "true";
    if (listing.flagged) f.flagged = listing.flagged === "true";
    if (listing.status) f.status = [listing.status];
    return f;
  };

  const rowsOf = () => [...tbody.querySelectorAll("tr[data-id]")];
  const select = (i) => {
    const rows = rowsOf();
    if (!rows.length) return;
    selected = Math.max(0, Math.min(rows.length - 1, i));
    rows.forEach((r, j) => {
      r.classList.toggle("selected", j === selected);
    });
    rows[selected].scrollIntoView({ block: "nearest" });
  };
  const verdictCell = (v) => (v ? badge(v, v) : h("span", { class: "muted" }, "—"));

  async function load() {
    const page = await api(
      "/episodes" +
        qs({
          ...listing,
          dataset: filters.dataset,
          reason: filters.reason,
          sort: failed && filters.sort !== "created" ? "created" : filters.sort,
          reviewed: filters.reviewed,
          cursor,
          limit: 50,
        }),
    );
    for (const ep of page.items) {
      const box = h("input", { type: "checkbox", class: "pick", "aria-label": `select ${ep.id}` });
      const tr = h(
        "tr",
        { "data-id": ep.id, tabindex: "-1" },
        h("td", { class: "pick" }, box),
        h("td", {}, h("a", { href: `#/episodes/${ep.id}`, title: ep.id }, short(ep.id)), queueThumb(ep)),
        h("td", {}, ep.dataset),
        h("td", {}, ep.task || "—"),
        h(
          "td",
          {},
          ep.flags.map((f) => badge(f.reason, "flag", why[f.reason])),
        ),
        failed
          ? h("td", { class: "note error" }, ep.error || "—")
          : h("td", { class: "num" }, fmt(metric(ep, "quality"))),
        h("td", { class: "verdict" }, verdictCell(ep.verdict)),
      );
      box.addEventListener("click", (e) => {
        e.stopPropagation();
        check(rowsOf().indexOf(tr), box.checked, e.shiftKey);
      });
      tr.addEventListener("click", (e) => {
        if (e.target instanceof HTMLAnchorElement) return;
        const i = rowsOf().indexOf(tr);
        if (e.shiftKey) check(i, true, true);
        select(i);
      });
      tr.addEventListener("dblclick", () => {
        location.hash = `#/episodes/${ep.id}`;
      });
      tbody.append(tr);
    }
    cursor = page.next_cursor;
    more.hidden = !cursor;
    if (selected < 0) select(0);
    if (!rowsOf().length) tbody.append(h("tr", {}, h("td", { colspan: 7, class: "muted" }, "Nothing here.")));
    showPicked();
    const seen = new Set([...tbody.querySelectorAll(".badge.flag")].map((b) => b.textContent));
    legend.replaceChildren(
      h("h2", {}, "What the reasons mean"),
      ...[...seen]
        .sort()
        .map((r) => h("div", { class: "reason" }, badge(r, "flag"), " ", h("span", { class: "why" }, why[r] || ""))),
    );
    legend.hidden = !seen.size;
  }
  more.addEventListener("click", load);

  // Selection for bulk verdicts: click a box, shift-click another to take the rows between.
  const picked = () => rowsOf().filter((r) => r.querySelector("input.pick").checked);
  const count = h("span", { id: "picked" });
  const bulkNote = h("input", { type: "text", id: "bulk-note", placeholder: "note (optional)", size: 28 });
  function check(i, on, range) {
    const rows = rowsOf();
    const [lo, hi] = range && anchor >= 0 ? [Math.min(anchor, i), Math.max(anchor, i)] : [i, i];
    for (let j = lo; j <= hi; j++) rows[j].querySelector("input.pick").checked = on;
    if (!range) anchor = i;
    showPicked();
  }
  function showPicked() {
    for (const r of rowsOf()) r.classList.toggle("checked", r.querySelector("input.pick").checked);
    count.textContent = `${picked().length} selected`;
  }
  async function bulk(verdict, everything) {
    const where = everything ? bulkFilter() : { ids: picked().map((r) => r.dataset.id) };
    if (!everything && !where.ids.length) {
      banner("Select episodes first (click a box; shift-click another to take the rows between).", "info");
      return;
    }
    const body = { filter: where, verdict, note: bulkNote.value };
    if (everything) {
      const dry = await api("/episodes/bulk-review", { method: "POST", body: { ...body, dry_run: true } });
      if (
        !confirm(
          `${verdict} ${dry.changed || dry.episode_ids.length} of the ${dry.matched} episodes this filter selects?`,
        )
      )
        return;
    }
    const r = await api("/episodes/bulk-review", { method: "POST", body });
    const done = new Set(r.episode_ids);
    for (const tr of rowsOf()) {
      if (done.has(tr.dataset.id) || (!everything && where.ids.includes(tr.dataset.id)))
        tr.querySelector("td.verdict").replaceChildren(verdictCell(verdict));
      tr.querySelector("input.pick").checked = false;
    }
    showPicked();
    banner(`${verdict}: ${r.changed} episodes changed (${r.matched - r.changed} already so).`, "info");
  }
  const bulkBar = canReview()
    ? h(
        "div",
        { class: "bulkbar", id: "bulk" },
        count,
        h(
          "button",
          { type: "button", class: "keep", id: "bulk-keep", onclick: () => bulk("keep", false) },
          "Keep selected",
        ),
        h(
          "button",
          { type: "button", class: "drop", id: "bulk-drop", onclick: () => bulk("drop", false) },
          "Drop selected",
        ),
        bulkNote,
        h(
          "button",
          {
            type: "button",
            id: "select-all",
            onclick: () => {
              const rows = rowsOf();
              const on = picked().length < rows.length;
              for (const r of rows) r.querySelector("input.pick").checked = on;
              showPicked();
            },
          },
          "Select all shown",
        ),
        h("span", { class: "muted" }, "or every episode of this filter:"),
        h("button", { type: "button", id: "bulk-keep-all", onclick: () => bulk("keep", true) }, "Keep all…"),
        h("button", { type: "button", id: "bulk-drop-all", onclick: () => bulk("drop", true) }, "Drop all…"),
      )
    : null;

  async function review(verdict) {
    const rows = rowsOf();
    if (!canReview() || selected < 0 || !rows[selected]) return;
    const tr = rows[selected];
    await api(`/episodes/${encodeURIComponent(tr.dataset.id)}/review`, { method: "POST", body: { verdict, note: "" } });
    tr.querySelector("td.verdict").replaceChildren(verdictCell(verdict));
    select(selected + 1);
  }
  reviewKeys({
    toggle: () => {
      const rows = rowsOf();
      if (rows[selected]) check(selected, !rows[selected].querySelector("input.pick").checked, false);
    },
    next: () => select(selected + 1),
    prev: () => select(selected - 1),
    open: () => {
      const rows = rowsOf();
      if (rows[selected]) location.hash = `#/episodes/${rows[selected].dataset.id}`;
    },
    keep: () => review("keep"),
    drop: () => review("drop"),
  });
  listen((kind, ev) => {
    if (kind !== "flagged" || (filters.dataset && ev.dataset !== filters.dataset)) return;
    fresh += 1;
    live.replaceChildren(
      `${fresh} newly flagged since this page opened — `,
      h(
        "a",
        {
          href: "#",
          onclick: (e) => {
            e.preventDefault();
            route();
          },
        },
        "reload",
      ),
    );
  });
  await load();
  return [
    h(
      "h1",
      {},
      {
        flagged: "Flagged episodes",
        unflagged: "Scored episodes without a flag",
        failed: "Episodes that failed to score",
        all: "All episodes",
      }[filters.show] || "Flagged episodes",
    ),
    controls,
    explain,
    live,
    h(
      "p",
      { class: "muted" },
      "Keys: ",
      h("kbd", {}, "j"),
      "/",
      h("kbd", {}, "k"),
      " move, ",
      h("kbd", {}, "Enter"),
      " open, ",
      h("kbd", {}, "a"),
      " keep, ",
      h("kbd", {}, "d"),
      " drop, ",
      h("kbd", {}, "x"),
      " select (shift-click selects a range). A verdict overrides the flags when mixing.",
    ),
    h(
      "table",
      { id: "queue" },
      h(
        "thead",
        {},
        h(
          "tr",
          {},
          ["", "Episode", "Dataset", "Task", "Reasons", failed ? "Error" : "Quality", "Verdict"].map((c) =>
            h("th", {}, c),
          ),
        ),
      ),
      tbody,
    ),
    more,
    bulkBar,
    legend,
  ];
}
