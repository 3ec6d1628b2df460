// Mixing: weight versus temperature, and a manifest preview.
import { api, qs } from "./api.js";
import { weightsChart } from "./charts.js";
import { badge, fmt, h, pct, short, table } from "./dom.js";

export async function mixingPage(params) {
  const temps = "0.05,0.1,0.2,0.3,0.5,0.75,1,1.5,2,3,5,10";
  const table0 = await api(`/mix/weights${qs({ T: temps })}`);
  const chart = h("div", { class: "chart", id: "weights-chart" });
  const keys = Object.keys(table0.temperatures)
    .filter((k) => ["0.1", "0.5", "1", "2", "5"].includes(k))
    .sort((a, b) => Number(a) - Number(b));
  const names = Object.keys(table0.sizes);
  const weightRows = names.map((n) =>
    h(
      "tr",
      {},
      h("td", {}, n),
      h("td", { class: "num" }, fmt(table0.sizes[n])),
      keys.map((k) => h("td", { class: "num" }, pct(table0.temperatures[k][n]))),
    ),
  );
  const f = {
    strategy: params.get("strategy") || "temperature",
    T: params.get("T") || "0.5",
    n: params.get("n") || "20",
    seed: params.get("seed") || "0",
  };
  const strategy = h(
    "select",
    { id: "mix-strategy" },
    ["temperature", "uniform", "proportional", "task-balanced", "quality-weighted"].map((s) =>
      h("option", { value: s, selected: s === f.strategy }, s),
    ),
  );
  const T = h("input", { id: "mix-T", value: f.T, size: 5 });
  const n = h("input", { id: "mix-n", type: "number", min: 1, max: 10000, value: f.n });
  const seed = h("input", { id: "mix-seed", type: "number", value: f.seed });
  const form = h(
    "form",
    { class: "inline", id: "mix-form" },
    h("label", {}, "Strategy", strategy),
    h("label", {}, "T", T),
    h("label", {}, "Entries (n)", n),
    h("label", {}, "Seed", seed),
    h("button", { class: "primary", type: "submit" }, "Preview"),
  );
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    location.hash = `#/mixing${qs({ strategy: strategy.value, T: T.value, n: n.value, seed: seed.value })}`;
  });
  const preview = h("div", { id: "mix-preview" });
  if (params.has("n")) {
    const q = { strategy: f.strategy, n: f.n, seed: f.seed };
    if (f.strategy === "temperature") q.T = f.T;
    const m = await api(`/mix${qs(q)}`);
    preview.append(
      h(
        "p",
        {},
        "Manifest ",
        h("code", {}, m.id),
        ` — ${m.n} entries. Store it with POST /mixes to fetch it unchanged later.`,
      ),
      m.warnings.length
        ? h(
            "div",
            { class: "card" },
            m.warnings.map((w) =>
              h("div", {}, badge("warning", "warn"), " ", typeof w === "string" ? w : JSON.stringify(w)),
            ),
          )
        : null,
      table(
        [
          "Dataset",
          { label: "Weight", num: 1 },
          { label: "Entries", num: 1 },
          { label: "Eligible", num: 1 },
          "Excluded",
          { label: "Repeats", num: 1 },
          { label: "Epochs", num: 1 },
        ],
        Object.entries(m.datasets).map(([d, v]) =>
          h(
            "tr",
            {},
            h("td", {}, d),
            h("td", { class: "num" }, pct(v.weight)),
            h("td", { class: "num" }, fmt(v.count)),
            h("td", { class: "num" }, fmt(v.eligible)),
            h(
              "td",
              {},
              Object.entries(v.excluded).map(([r, k]) => badge(`${r} ${k}`, "flag")),
            ),
            h("td", { class: "num" }, fmt(v.repeats)),
            h("td", { class: "num" }, fmt(v.epochs, 2)),
          ),
        ),
        { id: "mix-datasets" },
      ),
      h("h2", {}, "First entries"),
      table(
        ["Episode", "Dataset", "Task", "sha256"],
        m.entries
          .slice(0, 20)
          .map((e) =>
            h(
              "tr",
              {},
              h("td", {}, h("a", { href: `#/episodes/${e.episode_id}` }, short(e.episode_id))),
              h("td", {}, e.dataset),
              h("td", {}, e.task || "—"),
              h("td", { class: "muted" }, `${e.sha256.slice(0, 16)}…`),
            ),
          ),
      ),
    );
  }
  requestAnimationFrame(() => {
    if (names.length) weightsChart(chart, table0);
  });
  return [
    h("h1", {}, "Mixing"),
    h(
      "div",
      { class: "card" },
      h("h2", {}, "Weight versus temperature (eligible episodes)"),
      names.length ? chart : h("p", { class: "muted" }, "No eligible episode yet."),
      h(
        "div",
        { class: "legend-note" },
        "p_i ∝ n_i^(1/T): T = 1 is proportional to size, larger T flattens towards uniform, smaller T concentrates on the largest datasets.",
      ),
    ),
    names.length
      ? table(
          ["Dataset", { label: "Eligible", num: 1 }, ...keys.map((k) => ({ label: `T=${k}`, num: 1 }))],
          weightRows,
          { id: "weights-table" },
        )
      : null,
    h("h2", {}, "Manifest preview"),
    form,
    preview,
  ];
}
