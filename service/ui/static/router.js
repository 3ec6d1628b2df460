// The Winnow curator UI: a hash-routed page over the public API. No build step, no framework:
// ES modules served as they are. This module routes and boots; each page is a module of its own.
import { ApiError, api, KEY, reasons, state } from "./api.js";
import { banner, h } from "./dom.js";
import { datasetPage, datasetsPage } from "./page-datasets.js";
import { episodePage } from "./page-episode.js";
import { flaggedPage } from "./page-flagged.js";
import { loginPage } from "./page-login.js";
import { mixingPage } from "./page-mixing.js";
import { spotCheckPage } from "./page-spotcheck.js";

const ROUTES = [
  [/^login$/, (_m, p) => loginPage(p), null],
  [/^datasets$/, () => datasetsPage(), "datasets"],
  [/^datasets\/(.+)$/, (m) => datasetPage(decodeURIComponent(m[1])), "datasets"],
  [/^flagged$/, (_m, p) => flaggedPage(p), "flagged"],
  [/^episodes\/([^/]+)$/, (m) => episodePage(decodeURIComponent(m[1])), "flagged"],
  [/^spot-checks\/(\d+)$/, (m, p) => spotCheckPage(m[1], p), "datasets"],
  [/^mixing$/, (_m, p) => mixingPage(p), "mixing"],
];

export async function route() {
  for (const f of state.cleanup.splice(0)) f();
  const raw = location.hash.replace(/^#\/?/, "") || "datasets";
  const [path, query] = raw.split("?", 2);
  const params = new URLSearchParams(query || "");
  const main = document.getElementById("main");
  if (path !== "login" && !sessionStorage.getItem(KEY)) {
    location.hash = `#/login?next=${encodeURIComponent(`#/${raw}`)}`;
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
    for (const a of document.querySelectorAll("[data-nav]")) a.classList.toggle("active", a.dataset.nav === nav);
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
// Modules run after the document is parsed.
document.getElementById("signout").addEventListener("click", () => {
  sessionStorage.removeItem(KEY);
  state.me = null;
  location.hash = "#/login";
});
route();
