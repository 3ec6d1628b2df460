// Sign in with an API key, kept for this browser session only.
import { api, KEY, state } from "./api.js";
import { banner, h } from "./dom.js";

export async function loginPage(params) {
  const input = h("input", {
    type: "password",
    id: "api-key",
    autocomplete: "off",
    size: 60,
    placeholder: "wn_…",
    required: true,
  });
  const form = h(
    "form",
    { class: "inline", id: "login" },
    h("label", {}, "API key", input),
    h("button", { class: "primary", type: "submit" }, "Sign in"),
  );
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
    h(
      "p",
      {},
      "Enter a Winnow API key. It is kept for this browser session only and sent with each request; " +
        "the UI can do exactly what the key's role allows.",
    ),
    form,
  ];
}
