// Chart helpers over uPlot (vendored, see vendor/README.md). Each chart records what it drew in
// data-* attributes of its container, so a person or a browser test can check it against the API.
// uPlot is the vendored IIFE build, loaded by index.html as a global before the modules.
/* global uPlot */
const PALETTE = [
  "#2f6fde",
  "#e07b00",
  "#2e9d5b",
  "#c62828",
  "#7b4fc9",
  "#00838f",
  "#ad1457",
  "#6d4c41",
  "#546e7a",
  "#9e9d24",
];

function chartWidth(el) {
  return Math.max(320, Math.min(1200, (el.clientWidth || el.parentElement.clientWidth || 640) - 8));
}

// `row`: which line of labels under the top edge this one sits on, so close lines' labels
// do not overlap (see labelRows).
function vline(u, x, color, dash, label, row = 0) {
  const ctx = u.ctx;
  const px = u.valToPos(x, "x", true);
  if (!Number.isFinite(px) || px < u.bbox.left || px > u.bbox.left + u.bbox.width) return;
  ctx.save();
  ctx.strokeStyle = color;
  ctx.lineWidth = 1.5 * devicePixelRatio;
  ctx.setLineDash(dash.map((d) => d * devicePixelRatio));
  ctx.beginPath();
  ctx.moveTo(px, u.bbox.top);
  ctx.lineTo(px, u.bbox.top + u.bbox.height);
  ctx.stroke();
  if (label) {
    ctx.setLineDash([]);
    ctx.fillStyle = color;
    ctx.font = `${11 * devicePixelRatio}px system-ui, sans-serif`;
    const width = ctx.measureText(label).width;
    const right = px + 3 * devicePixelRatio + width <= u.bbox.left + u.bbox.width;
    const tx = right ? px + 3 * devicePixelRatio : px - 3 * devicePixelRatio - width;
    ctx.fillText(label, tx, u.bbox.top + (12 + 13 * row) * devicePixelRatio);
  }
  ctx.restore();
}

// Rows for labels at these x values: a label closer than `gap` css px to the previous one on
// a row goes down a row.
function labelRows(u, xs, gap = 44) {
  const order = xs
    .map((x, i) => [u.valToPos(x, "x"), i])
    .filter(([p]) => Number.isFinite(p))
    .sort((a, b) => a[0] - b[0]);
  const rows = new Array(xs.length).fill(0);
  const lastOnRow = [];
  for (const [p, i] of order) {
    let r = 0;
    while (lastOnRow[r] !== undefined && p - lastOnRow[r] < gap) r++;
    rows[i] = r;
    lastOnRow[r] = p;
  }
  return rows;
}

function band(u, x0, x1, color) {
  const a = u.valToPos(x0, "x", true);
  const b = u.valToPos(x1, "x", true);
  u.ctx.save();
  u.ctx.fillStyle = color;
  u.ctx.fillRect(a, u.bbox.top, Math.max(b - a, 2 * devicePixelRatio), u.bbox.height);
  u.ctx.restore();
}

// A histogram with the mean and the mean ± kσ lines the flags are judged at.
function histogramChart(el, hist, label) {
  el.replaceChildren();
  const centers = hist.counts.map((_, i) => (hist.edges[i] + hist.edges[i + 1]) / 2);
  const k = hist.sigmas;
  const opts = {
    width: chartWidth(el),
    height: 220,
    scales: { x: { time: false, range: [hist.edges[0], hist.edges[hist.edges.length - 1]] } },
    legend: { show: false },
    series: [
      { label },
      {
        label: "episodes",
        fill: "rgba(47,111,222,.35)",
        stroke: "#2f6fde",
        paths: uPlot.paths.bars({ size: [0.95, 100] }),
        points: { show: false },
      },
    ],
    axes: [{ label }, { label: "episodes" }],
    hooks: {
      draw: [
        (u) => {
          const [a, b, c] = labelRows(u, [hist.mean, hist.lower, hist.upper]);
          vline(u, hist.mean, "#16202c", [4, 3], "mean", a);
          vline(u, hist.lower, "#c62828", [6, 3], `−${k}σ`, b);
          vline(u, hist.upper, "#c62828", [6, 3], `+${k}σ`, c);
        },
      ],
    },
  };
  new uPlot(opts, [centers, hist.counts], el);
  el.dataset.bins = String(hist.counts.length);
  el.dataset.total = String(hist.counts.reduce((a, b) => a + b, 0));
  el.dataset.upper = String(hist.upper);
}

// Every dimension of a stream over time; gaps shaded, jerk hot spots and NaN steps marked.
// `onHover(t)` is called with the time under the cursor (seconds on the chart's axis).
function seriesChart(el, stream, title, onHover = null) {
  el.replaceChildren();
  const dims = stream.values.length;
  const series = [{ label: "t (s)" }];
  for (let i = 0; i < dims; i++) {
    series.push({
      label: stream.names?.[i] || `dim ${i}`,
      stroke: PALETTE[i % PALETTE.length],
      width: 1.2,
      spanGaps: false,
      points: { show: false },
    });
  }
  const opts = {
    width: chartWidth(el),
    height: 260,
    scales: { x: { time: false } },
    series,
    axes: [{ label: "seconds" }, { label: title }],
    hooks: {
      setCursor: [
        (u) => {
          const i = u.cursor.idx;
          if (onHover && i !== null && i !== undefined) onHover(u.data[0][i]);
        },
      ],
      draw: [
        (u) => {
          for (const [a, b] of stream.gaps) band(u, a, b, "rgba(120,120,120,.22)");
          for (const t of stream.hotspots) vline(u, t, "rgba(224,123,0,.8)", [2, 2], "");
          for (const t of stream.nonfinite) vline(u, t, "rgba(198,40,40,.9)", [], "");
        },
      ],
    },
  };
  new uPlot(opts, [stream.t, ...stream.values], el);
  el.dataset.dims = String(dims);
  el.dataset.points = String(stream.t.length);
  el.dataset.steps = String(stream.steps);
  el.dataset.firstValue = dims && stream.values[0].length ? String(stream.values[0][0]) : "";
  el.dataset.hotspots = String(stream.hotspots.length);
  el.dataset.gaps = String(stream.gaps.length);
  el.dataset.nonfinite = String(stream.nonfinite.length);
}

// Exercise 1 of the course: each dataset's weight as the temperature changes.
function weightsChart(el, table) {
  el.replaceChildren();
  const keys = Object.keys(table.temperatures).filter((k) => k !== "inf");
  keys.sort((a, b) => Number(a) - Number(b));
  const names = Object.keys(table.sizes);
  const series = [{ label: "T" }];
  const data = [keys.map(Number)];
  names.forEach((name, i) => {
    series.push({ label: name, stroke: PALETTE[i % PALETTE.length], width: 2 });
    data.push(keys.map((k) => table.temperatures[k][name]));
  });
  const opts = {
    width: chartWidth(el),
    height: 300,
    scales: { x: { time: false, distr: 3 }, y: { range: [0, 1] } },
    series,
    axes: [{ label: "temperature T (log scale)" }, { label: "weight" }],
  };
  new uPlot(opts, data, el);
  el.dataset.datasets = String(names.length);
  el.dataset.temperatures = String(keys.length);
}

export { histogramChart, PALETTE, seriesChart, weightsChart };
