// What the robot saw: per camera, the frame at the time under the cursor on the action chart,
// and a strip of frames over the episode with the camera's flagged ranges marked.
import { api } from "./api.js";
import { h } from "./dom.js";

const STRIP = 8;

// Camera topics, from the camera scorer's metrics (`camera:<topic>:frames`).
export function cameraTopics(ep) {
  return Object.keys(ep.metrics || {})
    .filter((k) => k.startsWith("camera:") && k.endsWith(":frames"))
    .map((k) => k.slice("camera:".length, -":frames".length))
    .sort();
}

// Flagged time ranges per camera, from the camera flags' details
// ("<topic>: frames are black or nearly for 2.0 s, 3.0 s to 5.0 s; <topic>: ...").
export function flaggedRanges(ep) {
  const out = {};
  for (const f of ep.flags || []) {
    if (!f.reason.startsWith("camera_")) continue;
    for (const part of (f.detail || "").split("; ")) {
      const topic = part.split(": ")[0];
      const m = part.match(/([\d.]+) s to ([\d.]+) s/);
      if (!m) continue;
      if (!out[topic]) out[topic] = [];
      out[topic].push({ reason: f.reason, from: Number(m[1]), to: Number(m[2]) });
    }
  }
  return out;
}

async function frameUrl(id, topic, t, width) {
  const q = new URLSearchParams({ topic, t: t.toFixed(1), width: String(width) });
  const res = await api(`/episodes/${encodeURIComponent(id)}/frames?${q}`, { raw: true, quiet: true });
  const blob = await res.blob();
  return { url: URL.createObjectURL(blob), t: Number(res.headers.get("Winnow-Frame-Time")), bytes: blob.size };
}

// One card per camera. Returns {cards, show(t)}: show(t) puts every camera's frame at t.
export function filmstrips(ep, duration) {
  const topics = cameraTopics(ep);
  const ranges = flaggedRanges(ep);
  const views = [];
  const cards = topics.map((topic, k) => {
    const big = h("img", { class: "frame", id: `frame-${k}`, alt: `${topic} frame`, "data-topic": topic });
    const label = h("span", { class: "muted", id: `frame-time-${k}` }, "");
    const strip = h("div", { class: "strip", id: `strip-${k}` });
    let pending = 0;
    const show = async (t) => {
      const ask = Math.max(0, Math.round(t * 10) / 10);
      if (big.dataset.requested === ask.toFixed(1)) return; // already shown
      const mine = ++pending;
      const f = await frameUrl(ep.id, topic, ask, 480);
      if (mine !== pending) return URL.revokeObjectURL(f.url); // a later hover won
      if (big.src) URL.revokeObjectURL(big.src);
      big.src = f.url;
      big.dataset.requested = ask.toFixed(1);
      big.dataset.frameTime = String(f.t);
      big.dataset.bytes = String(f.bytes);
      label.textContent = `frame at ${f.t.toFixed(2)} s (asked ${ask.toFixed(1)} s)`;
    };
    views.push(show);
    const marks = ranges[topic] || [];
    for (let i = 0; i < STRIP; i++) {
      const t = duration > 0 ? (duration * (i + 0.5)) / STRIP : 0;
      const hit = marks.find((r) => t >= r.from && t <= r.to);
      const thumb = h("img", {
        class: `thumb${hit ? " flagged" : ""}`,
        alt: `${t.toFixed(1)} s`,
        title: hit ? `${t.toFixed(1)} s — ${hit.reason}` : `${t.toFixed(1)} s`,
        onclick: () => show(t),
      });
      frameUrl(ep.id, topic, t, 160).then((f) => {
        thumb.src = f.url;
        thumb.dataset.frameTime = String(f.t);
      });
      strip.append(thumb);
    }
    const flagged = marks.length
      ? h(
          "div",
          { class: "legend-note" },
          "Flagged: ",
          ...marks.map((r) =>
            h(
              "button",
              { type: "button", class: "link", onclick: () => show(r.from) },
              `${r.reason} ${r.from}–${r.to} s`,
            ),
          ),
        )
      : null;
    return h(
      "div",
      { class: "card filmstrip" },
      h("div", { class: "title" }, `camera — ${topic}`),
      big,
      label,
      strip,
      flagged,
    );
  });
  const showAll = (t) => {
    for (const v of views) v(t);
  };
  if (topics.length) showAll(0);
  return { cards, show: showAll, ranges };
}

// One small frame for a row of the flagged queue: the start of the first flagged camera range,
// else the middle of the episode; null for an episode without cameras.
export function queueThumb(ep) {
  const topics = cameraTopics(ep);
  if (!topics.length) return null;
  const ranges = flaggedRanges(ep);
  const hit = topics.find((t) => ranges[t]);
  const topic = hit || topics[0];
  const duration = ep.metrics?.duration_s?.value || 0;
  const t = hit ? ranges[hit][0].from : duration / 2;
  const img = h("img", {
    class: "queue-thumb",
    alt: `${topic} at ${t.toFixed(1)} s`,
    title: `${topic} at ${t.toFixed(1)} s`,
  });
  frameUrl(ep.id, topic, t, 96)
    .then((f) => {
      img.src = f.url;
      img.dataset.frameTime = String(f.t);
    })
    .catch(() => img.remove());
  return img;
}
