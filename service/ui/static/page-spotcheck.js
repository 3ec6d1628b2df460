// A spot check: progress, agreement with the flags, and the next episode to review.
import { api, metric, reasonLine, reasons } from "./api.js";
import { fmt, h, pct } from "./dom.js";
import { streamCharts } from "./page-episode.js";
import { pressButtons, reviewButtons, reviewKeys } from "./review.js";
import { route } from "./router.js";

export async function spotCheckPage(id, params) {
  const c = await api(`/spot-checks/${encodeURIComponent(id)}`);
  await reasons();
  const done = c.total - c.remaining.length;
  const head = [
    h("h1", {}, `Spot check #${c.id} — ${c.dataset}`),
    h(
      "p",
      {},
      `${pct(c.fraction)} uniform sample (seed ${c.seed}): ${c.total} episodes. `,
      h("a", { href: `#/datasets/${encodeURIComponent(c.dataset)}` }, "dataset →"),
    ),
    h(
      "div",
      { class: "card", id: "spot-status" },
      h("div", {}, `Reviewed ${c.reviewed} / ${c.total}`),
      h("div", { class: "progress" }, h("div", { style: `width:${(100 * done) / Math.max(1, c.total)}%` })),
      h(
        "dl",
        { class: "kv" },
        h("dt", {}, "Agreement with the flags"),
        h("dd", {}, pct(c.agreement)),
        h("dt", {}, "Flag precision"),
        h("dd", {}, `${pct(c.flag_precision)} (of flagged episodes, the share you dropped)`),
        h("dt", {}, "Flag recall"),
        h("dd", {}, `${pct(c.flag_recall)} (of episodes you dropped, the share flagged)`),
        h("dt", {}, "Confusion"),
        h(
          "dd",
          {},
          Object.entries(c.confusion)
            .map(([k, v]) => `${k} ${v}`)
            .join(", "),
        ),
      ),
    ),
  ];
  const current = params.get("episode") || c.remaining[0];
  if (!current) return [...head, h("p", { id: "spot-done" }, "Every episode of this sample is reviewed.")];
  const ep = await api(`/episodes/${encodeURIComponent(current)}`);
  let series = null;
  try {
    series = await api(`/episodes/${encodeURIComponent(current)}/series?points=600`);
  } catch (_) {
    /* shown below */
  }
  reviewKeys(pressButtons);
  return [
    ...head,
    h(
      "h2",
      {},
      `Episode ${c.total - c.remaining.length + 1} of ${c.total}: `,
      h("a", { href: `#/episodes/${ep.id}`, id: "spot-episode" }, ep.id),
    ),
    h(
      "div",
      { class: "card" },
      h(
        "p",
        {},
        `task: ${ep.task || "—"} · quality ${fmt(metric(ep, "quality"))} · ` +
          `length ${fmt(metric(ep, "length"))} · success ${ep.success === null ? "unknown" : ep.success}`,
      ),
      ep.flags.length ? ep.flags.map(reasonLine) : h("p", { class: "muted" }, "No automatic flag."),
      reviewButtons(ep.id, async () => route()),
    ),
    series ? streamCharts(series) : h("p", { class: "muted" }, "Streams unavailable."),
  ];
}
