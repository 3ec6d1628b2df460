// Mixing: weight versus temperature, and a manifest preview.
import { api, qs } from "./api.js";
import { weightsChart } from "./charts.js";
import { badge, fmt, h, pct, short, table } from "./dom.js";

export async function mixingPage(params) {
  const temps = "0.05,0.1,0.2,0.3,0.5,0.75,1,1.5,2,3,5,10";
  const [table0, sets] = await Promise.all([api(`/mix/weights${qs({ T: temps })}`), api("/weight-sets")]);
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
    group_by: params.get("group_by") || "",
    weight_set: params.get("weight_set") || "",
    budget: params.get("budget") || "",
  };
  const strategy = h(
    "select",
    { id: "mix-strategy" },
    ["temperature", "uniform", "proportional", "task-balanced", "quality-weighted", "weights"].map((s) =>
      h("option", { value: s, selected: s === f.strategy }, s),
    ),
  );
  const T = h("input", { id: "mix-T", value: f.T, size: 5 });
  const n = h("input", { id: "mix-n", type: "number", min: 1, max: 10000, value: f.n });
  const seed = h("input", { id: "mix-seed", type: "number", value: f.seed });
  // Any grouping: the labels the index holds, or a metadata key typed in.
  const groupBy = h("input", {
    id: "mix-group-by",
    value: f.group_by,
    size: 12,
    list: "group-keys",
    placeholder: "dataset",
  });
  const groupKeys = h(
    "datalist",
    { id: "group-keys" },
    ["dataset", "task", "embodiment", "robot_id", "operator"].map((k) => h("option", { value: k })),
  );
  const weightSet = h(
    "select",
    { id: "mix-weight-set" },
    [["", "—"], ...sets.map((s) => [s.name, `${s.name} (v${s.version}, ${s.group_by})`])].map(([v, t]) =>
      h("option", { value: v, selected: v === f.weight_set }, t),
    ),
  );
  const budget = h("input", { id: "mix-budget", value: f.budget, size: 5, placeholder: "e.g. 0.2" });
  const form = h(
    "form",
    { class: "inline", id: "mix-form" },
    h("label", {}, "Strategy", strategy),
    h("label", {}, "T", T),
    h("label", {}, "Entries (n)", n),
    h("label", {}, "Seed", seed),
    h("label", {}, "Group by", groupBy, groupKeys),
    h("label", {}, "Weight set", weightSet),
    h("label", {}, "Budget (fraction)", budget),
    h("button", { class: "primary", type: "submit" }, "Preview"),
  );
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    location.hash = `#/mixing${qs({
      strategy: weightSet.value ? "weights" : strategy.value,
      T: T.value,
      n: n.value,
      seed: seed.value,
      group_by: groupBy.value,
      weight_set: weightSet.value,
      budget: budget.value,
    })}`;
  });
  const preview = h("div", { id: "mix-preview" });
  if (params.has("n")) {
    const q = { strategy: f.strategy, n: f.n, seed: f.seed, budget: f.budget };
    if (f.strategy === "temperature") q.T = f.T;
    if (f.strategy === "weights") q.weight_set = f.weight_set;
    else if (f.group_by) q.group_by = f.group_by;
    const m = await api(`/mix${qs(q)}`);
    // DOM append would write a null as the text "null": leave the absent parts out.
    const parts = [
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
      m.groups ? groupTable(m) : null,
      m.budget
        ? h(
            "p",
            { id: "mix-budget-note" },
            `Budget: ${fmt(m.budget.taken)} of ${fmt(m.budget.eligible)} eligible ${m.budget.unit} taken (${pct(m.budget.fraction)}).`,
          )
        : null,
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
    ];
    preview.append(...parts.filter((p) => p));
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
    setsCard(sets),
  ];
}

// The per-group table of a manifest that weighs groups (group_by, or a weight set's groups).
function groupTable(m) {
  return h(
    "div",
    {},
    h("h2", {}, `Groups (${m.group_by})`),
    table(
      ["Group", { label: "Weight", num: 1 }, { label: "Entries", num: 1 }, { label: "Eligible", num: 1 }, "Datasets"],
      Object.entries(m.groups).map(([g, v]) =>
        h(
          "tr",
          {},
          h("td", {}, g === "" ? h("span", { class: "muted" }, "(none)") : g),
          h("td", { class: "num" }, pct(v.weight)),
          h("td", { class: "num" }, fmt(v.count)),
          h("td", { class: "num" }, fmt(v.eligible)),
          h(
            "td",
            { class: "note" },
            Object.entries(v.datasets)
              .map(([d, k]) => `${d} ${k}`)
              .join(", "),
          ),
        ),
      ),
      { id: "mix-groups" },
    ),
  );
}

// Stored weight sets (PUT /weight-sets/{name}; learned ones say so in their source).
function setsCard(sets) {
  return h(
    "div",
    { class: "card", id: "weight-sets" },
    h("h2", {}, "Weight sets"),
    sets.length
      ? table(
          ["Name", "Version", "Group by", "Source", "Weights"],
          sets.map((s) =>
            h(
              "tr",
              {},
              h("td", {}, s.name),
              h("td", { class: "num" }, fmt(s.version)),
              h("td", {}, s.group_by),
              h("td", { class: "note" }, s.source || "—"),
              h(
                "td",
                { class: "note" },
                Object.entries(s.normalized)
                  .sort((a, b) => b[1] - a[1])
                  .slice(0, 6)
                  .map(([g, w]) => `${g} ${pct(w)}`)
                  .join(", "),
              ),
            ),
          ),
        )
      : h("p", { class: "muted" }, "None yet: PUT /weight-sets/{name}, or learn one (POST /weight-sets/{name}/learn)."),
  );
}
