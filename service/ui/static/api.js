// The public API with the signed-in key, its event stream, and what every page shares.
import { badge, fmt, h } from "./dom.js";

export const KEY = "winnow.key";
export const state = { me: null, reasons: {}, cleanup: [] };

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${sessionStorage.getItem(KEY) || ""}` };
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, {
    method: options.method || "GET",
    headers,
    body: options.body === undefined ? undefined : JSON.stringify(options.body),
    signal: options.signal,
  });
  if (!res.ok) {
    let code = `http_${res.status}`;
    let message = res.statusText;
    try {
      const err = (await res.json()).error;
      if (err) ({ code, message } = err);
    } catch (_) {
      /* not JSON */
    }
    if (res.status === 401 && !options.quiet) {
      sessionStorage.removeItem(KEY);
      state.me = null;
      location.hash = `#/login?next=${encodeURIComponent(location.hash || "#/datasets")}`;
    }
    throw new ApiError(res.status, code, message);
  }
  return options.raw ? res : res.json();
}

export const qs = (params) => {
  const p = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== "" && v !== null && v !== undefined) p.set(k, v);
  const s = p.toString();
  return s ? `?${s}` : "";
};

// A server-sent event stream read with fetch, since EventSource cannot send the API key.
export function listen(onEvent) {
  const ctl = new AbortController();
  (async () => {
    try {
      const res = await api("/events", { raw: true, signal: ctl.signal, quiet: true });
      const reader = res.body.getReader();
      const decoder = new TextDecoder();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += decoder.decode(value, { stream: true });
        for (let cut = buf.indexOf("\n\n"); cut >= 0; cut = buf.indexOf("\n\n")) {
          const block = buf.slice(0, cut);
          buf = buf.slice(cut + 2);
          const ev = { kind: "message", data: "" };
          for (const line of block.split("\n")) {
            if (line.startsWith("event: ")) ev.kind = line.slice(7);
            else if (line.startsWith("data: ")) ev.data += line.slice(6);
          }
          if (ev.data) onEvent(ev.kind, JSON.parse(ev.data));
        }
      }
    } catch (_) {
      /* aborted on navigation, or the stream closed */
    }
  })();
  state.cleanup.push(() => ctl.abort());
}

export async function reasons() {
  if (!Object.keys(state.reasons).length) state.reasons = await api("/flags/reasons");
  return state.reasons;
}

// A flag in words first (its detail says what was found), the numbers after it.
export function reasonLine(flag) {
  const why = state.reasons[flag.reason] || "";
  const numbers = [
    flag.value !== null ? `value ${fmt(flag.value)}` : null,
    flag.threshold !== null ? `threshold ${fmt(flag.threshold)}` : null,
  ].filter((x) => x);
  return h(
    "div",
    { class: "reason" },
    badge(flag.reason, "flag", why),
    " ",
    flag.detail ? h("span", { class: "found" }, flag.detail) : null,
    numbers.length
      ? h("span", { class: "muted" }, flag.detail ? ` (${numbers.join(", ")})` : numbers.join(" vs "))
      : null,
    h("div", { class: "why" }, why),
  );
}

export function canAdmin() {
  return !!state.me && state.me.permissions.includes("admin");
}

export function metric(ep, name) {
  const m = ep.metrics[name];
  return m ? m.value : null;
}

export function canReview() {
  return !!state.me && state.me.permissions.includes("review");
}
