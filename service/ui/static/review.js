// Reviewing: the keep/drop buttons and the keyboard shortcuts of the review pages.
import { api, canReview, state } from "./api.js";
import { h } from "./dom.js";

export function reviewButtons(episodeId, onDone) {
  if (!canReview()) return h("p", { class: "muted" }, `A ${state.me ? state.me.role : ""} key cannot review.`);
  const note = h("input", { type: "text", placeholder: "note (optional)", size: 40, id: "review-note" });
  const send = async (verdict) => {
    const r = await api(`/episodes/${encodeURIComponent(episodeId)}/review`, {
      method: "POST",
      body: { verdict, note: note.value },
    });
    note.value = "";
    await onDone(r);
  };
  return h(
    "div",
    { class: "controls" },
    h("button", { class: "keep", id: "review-keep", type: "button", onclick: () => send("keep") }, "Keep (a)"),
    h("button", { class: "drop", id: "review-drop", type: "button", onclick: () => send("drop") }, "Drop (d)"),
    note,
  );
}

// Keys that review: a keep, d drop; in a queue j/k (or arrows) move and Enter (or o) opens.
const KEYMAP = {
  a: "keep",
  d: "drop",
  j: "next",
  ArrowDown: "next",
  k: "prev",
  ArrowUp: "prev",
  Enter: "open",
  o: "open",
  x: "toggle",
};

// On a page with the review buttons: a and d press them.
export const pressButtons = {
  keep: () => document.getElementById("review-keep")?.click(),
  drop: () => document.getElementById("review-drop")?.click(),
};

// The one keyboard handler of every review page; `actions` names what each key does there.
export function reviewKeys(actions) {
  onKeys((e) => {
    const name = KEYMAP[e.key];
    const act = name && actions[name];
    if (!act) return;
    act();
    if (name === "next" || name === "prev") e.preventDefault();
  });
}

function onKeys(handler) {
  const fn = (e) => {
    if (
      e.target instanceof HTMLInputElement ||
      e.target instanceof HTMLTextAreaElement ||
      e.target instanceof HTMLSelectElement ||
      e.ctrlKey ||
      e.metaKey ||
      e.altKey
    )
      return;
    handler(e);
  };
  document.addEventListener("keydown", fn);
  state.cleanup.push(() => document.removeEventListener("keydown", fn));
}
