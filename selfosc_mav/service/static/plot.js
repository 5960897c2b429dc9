// The page's plots: lines over time on a canvas, no library (the live oscillation, the verification step).
"use strict";

// Lines over time on a canvas: "left" series share an auto-scaled axis, "right" ones a fixed [-1.1, 1.1].
function drawPlot(canvas, t, lines, xlabel) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = { l: 56, r: 48, t: 12, b: 34 };
  ctx.clearRect(0, 0, w, h);
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, w, h);
  if (!t.length) return;
  const t0 = t[0], t1 = Math.max(t[t.length - 1], t0 + 1e-6);
  const left = lines.filter((l) => l.side !== "right").flatMap((l) => l.y).filter(Number.isFinite);
  let lo = Math.min(...left), hi = Math.max(...left);
  if (!Number.isFinite(lo)) { lo = -1; hi = 1; }
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const margin = (hi - lo) * 0.08;
  lo -= margin; hi += margin;
  const X = (v) => pad.l + ((v - t0) / (t1 - t0)) * (w - pad.l - pad.r);
  const Y = (v, side) => {
    const [a, b] = side === "right" ? [-1.1, 1.1] : [lo, hi];
    return h - pad.b - ((v - a) / (b - a)) * (h - pad.t - pad.b);
  };
  ctx.strokeStyle = "#ddd";
  ctx.fillStyle = "#333";
  ctx.font = "12px sans-serif";
  ctx.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const v = lo + ((hi - lo) * i) / 4, y = Y(v, "left");
    ctx.beginPath(); ctx.moveTo(pad.l, y); ctx.lineTo(w - pad.r, y); ctx.stroke();
    ctx.fillText(fmt(v, 3), 4, y + 4);
  }
  for (let i = 0; i <= 5; i++) {
    const v = t0 + ((t1 - t0) * i) / 5, x = X(v);
    ctx.fillText(fmt(v, 3), x - 10, h - pad.b + 16);
  }
  if (lines.some((l) => l.side === "right")) {
    for (const v of [-1, 0, 1]) ctx.fillText(String(v), w - pad.r + 8, Y(v, "right") + 4);
  }
  ctx.fillText(xlabel, w / 2 - 60, h - 4);
  let legendX = pad.l + 8;
  for (const line of lines) {
    ctx.strokeStyle = line.color;
    ctx.lineWidth = 1.6;
    ctx.beginPath();
    let prev = null;
    line.y.forEach((v, i) => {
      if (!Number.isFinite(v)) return;
      const x = X(t[i]), y = Y(v, line.side);
      if (prev === null) ctx.moveTo(x, y);
      else if (line.step) { ctx.lineTo(x, prev); ctx.lineTo(x, y); } else ctx.lineTo(x, y);
      prev = y;
    });
    ctx.stroke();
    ctx.fillStyle = line.color;
    ctx.fillText(line.label, legendX, pad.t + 12);
    legendX += ctx.measureText(line.label).width + 24;
  }
}
