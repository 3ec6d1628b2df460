// The datasets list and one dataset's report, histograms, normalisation and spot checks.
import { api, canAdmin, canReview, qs, state } from "./api.js";
import { histogramChart } from "./charts.js";
import { badge, banner, fmt, h, pct, table } from "./dom.js";

export async function datasetsPage() {
  const [list, summary] = await Promise.all([api("/datasets"), api("/flags/summary")]);
  const rows = list.map((d) => {
    const flags = summary[d.name] || {};
    return h(
      "tr",
      { "data-dataset": d.name },
      h("td", {}, h("a", { href: `#/datasets/${encodeURIComponent(d.name)}` }, d.name)),
      h("td", { class: "num" }, fmt(d.episodes)),
      h("td", { class: "num" }, fmt(d.by_status.scored || 0)),
      h("td", { class: "num" }, fmt((d.by_status.queued || 0) + (d.by_status.scoring || 0))),
      h(
        "td",
        { class: "num" },
        d.by_status.failed
          ? h(
              "a",
              { href: `#/flagged${qs({ show: "failed", dataset: d.name })}`, title: "the failed episodes and why" },
              fmt(d.by_status.failed),
            )
          : "0",
      ),
      h(
        "td",
        {},
        Object.entries(flags).map(([r, n]) =>
          h(
            "a",
            { href: `#/flagged${qs({ dataset: d.name, reason: r })}` },
            badge(`${r} ${n}`, "flag", state.reasons[r]),
          ),
        ),
      ),
    );
  });
  return [
    h("h1", {}, "Datasets"),
    list.length
      ? table(
          [
            "Dataset",
            { label: "Episodes", num: 1 },
            { label: "Scored", num: 1 },
            { label: "Waiting", num: 1 },
            { label: "Failed", num: 1 },
            "Flags",
          ],
          rows,
          { id: "datasets" },
        )
      : h("p", { class: "muted" }, "No episodes yet. Upload one with POST /episodes or `winnow demo`."),
  ];
}

export async function datasetPage(name) {
  const enc = encodeURIComponent(name);
  const [rep, norm, checks, config, policy] = await Promise.all([
    api(`/datasets/${enc}/report`),
    api(`/datasets/${enc}/normalization`),
    api(`/datasets/${enc}/spot-checks`),
    api(`/datasets/${enc}/config`),
    api(`/datasets/${enc}/policy`),
  ]);
  const checkRows = Object.entries(rep.checks).map(([k, c]) =>
    h(
      "tr",
      {},
      h("td", {}, k),
      h("td", {}, badge(c.status, c.status)),
      h("td", { class: "num" }, fmt(c.value)),
      h("td", { class: "muted" }, c.rule),
    ),
  );
  const ln = rep.length || {};
  const stats = h(
    "dl",
    { class: "kv" },
    h("dt", {}, "Episodes"),
    h(
      "dd",
      {},
      `${fmt(rep.episodes)} (${fmt(rep.scored)} scored, ${fmt(rep.failed)} failed, ${fmt(rep.flagged)} flagged)`,
    ),
    h("dt", {}, "Success rate"),
    h("dd", {}, `${pct(rep.success.rate)} of ${fmt(rep.success.known)} known (coverage ${pct(rep.success.coverage)})`),
    h("dt", {}, "Length"),
    h("dd", {}, rep.length ? `${fmt(ln.mean, 1)} ± ${fmt(ln.std, 1)} [${fmt(ln.min)}, ${fmt(ln.max)}]` : "—"),
    h("dt", {}, "Transitions"),
    h("dd", {}, fmt(rep.total_transitions)),
    h("dt", {}, "Jerk"),
    h(
      "dd",
      {},
      rep.jerk
        ? `mean ${fmt(rep.jerk.mean)}, max ${fmt(rep.jerk.max)}, ${rep.jerk.above_mean_plus_2sigma} above mean + 2σ`
        : "—",
    ),
    h("dt", {}, "Diversity"),
    h(
      "dd",
      {},
      rep.diversity.mean !== null
        ? `pairwise ${fmt(rep.diversity.mean)} ± ${fmt(rep.diversity.std)}, ${rep.diversity.clusters} clusters (sample of ${rep.diversity.sample_size})`
        : "—",
    ),
  );
  const lengthChart = h("div", { class: "chart", id: "hist-length" });
  const jerkChart = h("div", { class: "chart", id: "hist-jerk" });
  const normRows = (norm.per_dim || []).map((d, i) =>
    h(
      "tr",
      {},
      h("td", {}, d.name || `dim ${i}`),
      ...["mean", "std", "min", "max", "q01", "q99"].map((k) => h("td", { class: "num" }, fmt(d[k]))),
    ),
  );
  const dimRows = rep.actions.per_dim.map((d) =>
    h(
      "tr",
      {},
      h("td", {}, d.name || `dim ${d.dim}`),
      h("td", { class: "num" }, fmt(d.mean)),
      h("td", { class: "num" }, fmt(d.std)),
      h("td", { class: "num" }, fmt(d.min)),
      h("td", { class: "num" }, fmt(d.max)),
      h("td", { class: "num" }, pct(d.utilisation)),
    ),
  );
  const out = [
    h("h1", {}, `Dataset ${name}`),
    h(
      "p",
      { class: "controls", id: "dataset-links" },
      h("a", { href: `#/flagged${qs({ dataset: name })}` }, "Flagged episodes →"),
      h("a", { href: `#/flagged${qs({ show: "unflagged", dataset: name })}` }, "Scored without a flag →"),
      h("a", { href: `#/flagged${qs({ show: "failed", dataset: name })}` }, `Failed (${fmt(rep.failed)}) →`),
    ),
    h(
      "div",
      { class: "grid" },
      h("div", { class: "card" }, h("h2", {}, "Basic statistics"), stats),
      h(
        "div",
        { class: "card" },
        h("h2", {}, "Quality checks"),
        table(["Check", "Status", { label: "Value", num: 1 }, "Rule"], checkRows, { id: "checks" }),
      ),
    ),
    h(
      "div",
      { class: "grid" },
      h(
        "div",
        { class: "card" },
        h("div", { class: "title" }, "Episode length (steps)"),
        lengthChart,
        h("div", { class: "legend-note" }, "Dashed red: mean ± 3σ, where length outliers are flagged."),
      ),
      h(
        "div",
        { class: "card" },
        h("div", { class: "title" }, "Jerk (time-normalised, per s³; baseline episodes)"),
        jerkChart,
        h(
          "div",
          { class: "legend-note" },
          "Dashed red: mean ± 2σ; episodes beyond +2σ (each judged without itself) are jerk outliers.",
        ),
      ),
    ),
    h(
      "div",
      { class: "grid" },
      h(
        "div",
        { class: "card" },
        h(
          "h2",
          {},
          `Actions (${rep.actions.dims} dims over ${rep.actions.episodes} baseline episodes, utilisation: ${rep.actions.utilisation_basis})`,
        ),
        table(
          [
            "",
            { label: "μ", num: 1 },
            { label: "σ", num: 1 },
            { label: "min", num: 1 },
            { label: "max", num: 1 },
            { label: "utilisation", num: 1 },
          ],
          dimRows,
        ),
      ),
      h(
        "div",
        { class: "card" },
        h("h2", {}, "Normalisation statistics (scored, unflagged)"),
        h(
          "p",
          { class: "muted" },
          `${fmt(norm.episodes)} episodes, ${fmt(norm.steps)} steps; quantiles from ${fmt(norm.quantile_sample_rows)} sampled rows.`,
        ),
        table(["", ...["mean", "std", "min", "max", "q01", "q99"].map((l) => ({ label: l, num: 1 }))], normRows, {
          id: "normalization",
        }),
      ),
    ),
  ];
  const checksCard = h(
    "div",
    { class: "card", id: "spot-checks" },
    h("h2", {}, "Spot checks"),
    checks.length
      ? table(
          ["#", "Sample", "Reviewed", "Agreement", "Flag precision", "Flag recall"],
          checks.map((c) =>
            h(
              "tr",
              {},
              h("td", {}, h("a", { href: `#/spot-checks/${c.id}` }, `#${c.id}`)),
              h("td", {}, `${pct(c.fraction)} (seed ${c.seed})`),
              h("td", {}, `${c.reviewed} / ${c.total}`),
              h("td", {}, pct(c.agreement)),
              h("td", {}, pct(c.flag_precision)),
              h("td", {}, pct(c.flag_recall)),
            ),
          ),
        )
      : h("p", { class: "muted" }, "No spot check yet."),
  );
  if (canReview()) {
    const fraction = h("input", {
      type: "number",
      step: "0.01",
      min: "0.01",
      max: "1",
      value: "0.05",
      id: "spot-fraction",
    });
    const seed = h("input", { type: "number", value: "0", id: "spot-seed" });
    checksCard.append(
      h(
        "form",
        { class: "inline" },
        h("label", {}, "Fraction", fraction),
        h("label", {}, "Seed", seed),
        h(
          "button",
          {
            type: "button",
            class: "primary",
            id: "start-spot-check",
            onclick: async () => {
              const c = await api(`/datasets/${enc}/spot-checks`, {
                method: "POST",
                body: { fraction: Number(fraction.value), seed: Number(seed.value) },
              });
              location.hash = `#/spot-checks/${c.id}`;
            },
          },
          "Draw a spot-check sample",
        ),
      ),
    );
    const worst = h("input", { type: "number", step: "0.01", min: "0.01", max: "1", value: "0.1" });
    checksCard.append(
      h(
        "form",
        { class: "inline" },
        h("label", {}, "Worst fraction by quality", worst),
        h(
          "button",
          {
            type: "button",
            onclick: async () => {
              if (!confirm(`Flag the worst ${pct(Number(worst.value))} of ${name} as worst_fraction?`)) return;
              const r = await api(`/datasets/${enc}/worst${qs({ fraction: worst.value })}`, { method: "POST" });
              banner(`${r.flagged} episodes flagged worst_fraction.`, "info");
            },
          },
          "Flag them",
        ),
      ),
    );
  }
  out.push(checksCard);
  out.push(settingsCard(name, config, policy));
  requestAnimationFrame(() => {
    if (rep.histograms.length) histogramChart(lengthChart, rep.histograms.length, "steps");
    else lengthChart.append(h("p", { class: "muted" }, "No scored episode."));
    if (rep.histograms.jerk) histogramChart(jerkChart, rep.histograms.jerk, "jerk");
    else jerkChart.append(h("p", { class: "muted" }, "No scored episode."));
  });
  return out;
}

// The dataset's mapping (which topics and fields are scored, where labels live) and its quality
// policy. An admin edits them as JSON; "Preview" decodes the most recent stored episodes under
// the edited mapping without changing anything (PUT ?dry_run=true).
function settingsCard(name, config, policy) {
  const enc = encodeURIComponent(name);
  const { name: _n, check: _c, ...mapping } = config;
  const card = h("div", { class: "card", id: "settings" }, h("h2", {}, "Mapping and policy"));
  const editable = canAdmin();
  const mapText = h(
    "textarea",
    { class: "json", id: "config-json", readonly: !editable },
    JSON.stringify(mapping, null, 2),
  );
  const polText = h(
    "textarea",
    { class: "json", id: "policy-json", readonly: !editable },
    JSON.stringify(policy.policy, null, 2),
  );
  const preview = h("div", { id: "config-check" });
  const parse = (el) => {
    try {
      return JSON.parse(el.value);
    } catch (err) {
      throw new Error(`not JSON: ${err.message}`);
    }
  };
  const showCheck = (check) => {
    const rows = check.episodes.map((e) =>
      h(
        "tr",
        {},
        h("td", {}, h("a", { href: `#/episodes/${e.episode_id}` }, e.episode_id.slice(0, 12))),
        h("td", {}, e.ok ? badge("decodes", "pass") : badge("does not", "drop")),
        h(
          "td",
          {},
          Object.entries(e.dims)
            .map(([role, n]) => `${role} ${n}`)
            .join(", ") || "—",
        ),
        h(
          "td",
          { class: "note" },
          Object.entries(e.names)
            .map(([role, ns]) => `${role}: ${ns.slice(0, 8).join(", ")}${ns.length > 8 ? ", …" : ""}`)
            .join("; "),
        ),
        h(
          "td",
          { class: "note" },
          e.error ||
            [
              ...(e.missing.length ? [`no message on ${e.missing.join(", ")}`] : []),
              ...Object.entries(e.mismatched || {}).map(
                ([role, why]) => `${role}: does not fit the dataset's order (${why})`,
              ),
            ].join("; "),
        ),
      ),
    );
    preview.replaceChildren(
      h(
        "p",
        {},
        `${check.decodes} of the ${check.checked} most recent episodes decode${check.applied ? " (saved)" : " (nothing changed)"}.`,
      ),
      h("div", { class: "scroll" }, table(["Episode", "", "Dims", "Names", "Notes"], rows, { id: "check-table" })),
    );
  };
  // A dimension order left as it was loaded is left out: the server keeps it while the role
  // reads the same topics and fields, and pins a new one from the next scoring where not.
  const same = (a, b) => JSON.stringify(a ?? null) === JSON.stringify(b ?? null);
  const withoutStaleNames = (body) => {
    for (const key of ["action_names", "observation_names"]) {
      if (same(body[key], mapping[key])) delete body[key];
    }
    return body;
  };
  const put = async (dry) => {
    const r = await api(`/datasets/${enc}/config${dry ? "?dry_run=true" : ""}`, {
      method: "PUT",
      body: withoutStaleNames(parse(mapText)),
    });
    if (r.check) showCheck(r.check);
    if (!dry) banner("Mapping saved; the dataset's episodes are re-scored in the background.", "info");
  };
  card.append(
    h(
      "div",
      { class: "grid" },
      h(
        "div",
        {},
        h("h3", {}, "Mapping"),
        mapText,
        editable
          ? h(
              "div",
              { class: "controls" },
              h("button", { type: "button", id: "config-preview", onclick: () => put(true) }, "Preview (dry run)"),
              h(
                "button",
                { type: "button", class: "primary", id: "config-save", onclick: () => put(false) },
                "Save mapping",
              ),
            )
          : h("p", { class: "muted" }, "An admin key can edit these."),
      ),
      h(
        "div",
        {},
        h("h3", {}, `Policy (version ${policy.version})`),
        polText,
        editable
          ? h(
              "div",
              { class: "controls" },
              h(
                "button",
                {
                  type: "button",
                  class: "primary",
                  id: "policy-save",
                  onclick: async () => {
                    const r = await api(`/datasets/${enc}/policy`, { method: "PUT", body: parse(polText) });
                    banner(`Policy version ${r.version} saved; the dataset is re-scored in the background.`, "info");
                  },
                },
                "Save policy",
              ),
            )
          : null,
      ),
    ),
    preview,
  );
  return card;
}
