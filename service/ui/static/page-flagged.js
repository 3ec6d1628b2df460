// The flagged queue: filters, keyboard review, live count of newly flagged episodes.
import { api, canReview, listen, metric, qs, reasons } from "./api.js";
import { badge, fmt, h, short } from "./dom.js";
import { reviewKeys } from "./review.js";
import { route } from "./router.js";

export async function flaggedPage(params) {
  const [list, why] = await Promise.all([api("/datasets"), reasons()]);
  const filters = {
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
          flagged: "true",
          dataset: filters.dataset,
          reason: filters.reason,
          sort: filters.sort,
          reviewed: filters.reviewed,
          cursor,
          limit: 50,
        }),
    );
    for (const ep of page.items) {
      const tr = h(
        "tr",
        { "data-id": ep.id, tabindex: "-1" },
        h("td", {}, h("a", { href: `#/episodes/${ep.id}`, title: ep.id }, short(ep.id))),
        h("td", {}, ep.dataset),
        h("td", {}, ep.task || "—"),
        h(
          "td",
          {},
          ep.flags.map((f) => badge(f.reason, "flag", why[f.reason])),
        ),
        h("td", { class: "num" }, fmt(metric(ep, "quality"))),
        h("td", { class: "verdict" }, verdictCell(ep.verdict)),
      );
      tr.addEventListener("click", (e) => {
        if (!(e.target instanceof HTMLAnchorElement)) select(rowsOf().indexOf(tr));
      });
      tr.addEventListener("dblclick", () => {
        location.hash = `#/episodes/${ep.id}`;
      });
      tbody.append(tr);
    }
    cursor = page.next_cursor;
    more.hidden = !cursor;
    if (selected < 0) select(0);
    if (!rowsOf().length) tbody.append(h("tr", {}, h("td", { colspan: 6, class: "muted" }, "Nothing flagged here.")));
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

  async function review(verdict) {
    const rows = rowsOf();
    if (!canReview() || selected < 0 || !rows[selected]) return;
    const tr = rows[selected];
    await api(`/episodes/${encodeURIComponent(tr.dataset.id)}/review`, { method: "POST", body: { verdict, note: "" } });
    tr.querySelector("td.verdict").replaceChildren(verdictCell(verdict));
    select(selected + 1);
  }
  reviewKeys({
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
    h("h1", {}, "Flagged episodes"),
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
      " drop. A verdict overrides the flags when mixing.",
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
          ["Episode", "Dataset", "Task", "Reasons", "Quality", "Verdict"].map((c) => h("th", {}, c)),
        ),
      ),
      tbody,
    ),
    more,
    legend,
  ];
}
