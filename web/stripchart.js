// A strip chart of one axis on a Canvas 2D: the last `windowS` seconds of some columns of a
// RingBuffer (mm against s), with the gating threshold band around 0 and beam-on periods
// shaded. Colours come from the page's CSS custom properties (one source with the legend).

const PAD = { left: 44, right: 10, top: 8, bottom: 20 }; // CSS px
const RANGES_MM = [1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100, 150, 200];
const STEPS_MM = [0.5, 1, 2, 2.5, 5, 10, 20, 25, 50, 100];
const GAP_S = 0.5; // a longer gap between samples breaks the line
const TIME_STEP_S = 5;

function cssColor(node, name) {
  return getComputedStyle(node).getPropertyValue(name).trim() || "#000";
}

export class StripChart {
  /** `series`: [{column, colorVar, width (px), dash ([px]), negate}] drawn in order.
   * `beamColumn`, `timeColumn`: ring columns of the beam flag (1/0) and time (s). */
  constructor(canvas, ring, series, { timeColumn = "t", beamColumn = "beam_on", windowS = 30 } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.ring = ring;
    this.series = series.map((s) => ({ ...s, color: cssColor(canvas, s.colorVar) }));
    this.timeColumn = timeColumn;
    this.beamColumn = beamColumn;
    this.windowS = windowS;
    this.thresholdMm = null;
    this.rangeMm = RANGES_MM[0]; // half-height of the y axis, mm
    this.colors = {
      grid: cssColor(canvas, "--chart-grid"),
      axis: cssColor(canvas, "--chart-axis"),
      text: cssColor(canvas, "--chart-text"),
      band: cssColor(canvas, "--chart-band"),
      bandEdge: cssColor(canvas, "--chart-band-edge"),
      beam: cssColor(canvas, "--chart-beam"),
      background: cssColor(canvas, "--chart-background"),
    };
    this.width = 0;
    this.height = 0;
  }

  /** The gating threshold (mm) drawn as a band ±threshold around 0; null hides it. */
  setThreshold(mm) {
    this.thresholdMm = Number.isFinite(mm) ? mm : null;
  }

  /** Match the backing store to the canvas's CSS size and the device pixel ratio. Returns
   * true when the size changed. */
  fitToElement() {
    const ratio = window.devicePixelRatio || 1;
    const width = Math.max(1, Math.round(this.canvas.clientWidth));
    const height = Math.max(1, Math.round(this.canvas.clientHeight));
    if (width === this.width && height === this.height && this.ratio === ratio) return false;
    this.width = width;
    this.height = height;
    this.ratio = ratio;
    this.canvas.width = Math.round(width * ratio);
    this.canvas.height = Math.round(height * ratio);
    return true;
  }

  /** Largest |value| (mm) of the visible samples over all series. */
  visibleMax(t0) {
    const ring = this.ring;
    let max = 0;
    for (let i = 0; i < ring.length; i++) {
      if (ring.get(this.timeColumn, i) < t0) continue;
      for (const s of this.series) {
        const v = Math.abs(ring.get(s.column, i));
        if (v > max) max = v;
      }
    }
    return max;
  }

  /** Grow the y range at once; shrink it only when the data would fill under 60 %. */
  updateRange(t0) {
    const needed = Math.max(this.visibleMax(t0) * 1.1, (this.thresholdMm ?? 0) * 1.5);
    const fit = RANGES_MM.find((r) => r >= needed) ?? RANGES_MM[RANGES_MM.length - 1];
    if (fit > this.rangeMm || needed < 0.6 * this.rangeMm) this.rangeMm = fit;
  }

  draw() {
    this.fitToElement();
    const { ctx, ring, width, height } = this;
    ctx.setTransform(this.ratio, 0, 0, this.ratio, 0, 0);
    ctx.fillStyle = this.colors.background;
    ctx.fillRect(0, 0, width, height);

    const plot = {
      x: PAD.left,
      y: PAD.top,
      w: Math.max(1, width - PAD.left - PAD.right),
      h: Math.max(1, height - PAD.top - PAD.bottom),
    };
    const tNow = ring.length ? ring.last(this.timeColumn) : 0;
    const t0 = tNow - this.windowS;
    this.updateRange(t0);
    const range = this.rangeMm;
    const xOf = (t) => plot.x + ((t - t0) / this.windowS) * plot.w;
    const yOf = (mm) => plot.y + ((range - mm) / (2 * range)) * plot.h;

    ctx.save();
    ctx.beginPath();
    ctx.rect(plot.x, plot.y, plot.w, plot.h);
    ctx.clip();
    this.drawBeam(xOf, plot);
    this.drawBand(yOf, plot);
    this.drawGrid(xOf, yOf, plot, tNow, range);
    for (const s of this.series) this.drawSeries(s, xOf, yOf);
    ctx.restore();

    this.drawAxes(xOf, yOf, plot, tNow, range);
  }

  drawBeam(xOf, plot) {
    const { ctx, ring } = this;
    ctx.fillStyle = this.colors.beam;
    let runStart = null;
    for (let i = 0; i < ring.length; i++) {
      const t = ring.get(this.timeColumn, i);
      const on = ring.get(this.beamColumn, i) === 1;
      if (on && runStart === null) runStart = t;
      if (!on && runStart !== null) {
        ctx.fillRect(xOf(runStart), plot.y, xOf(t) - xOf(runStart), plot.h);
        runStart = null;
      }
    }
    if (runStart !== null) {
      const tEnd = ring.last(this.timeColumn);
      ctx.fillRect(xOf(runStart), plot.y, Math.max(1, xOf(tEnd) - xOf(runStart)), plot.h);
    }
  }

  drawBand(yOf, plot) {
    if (this.thresholdMm === null) return;
    const { ctx } = this;
    const top = yOf(this.thresholdMm);
    const bottom = yOf(-this.thresholdMm);
    ctx.fillStyle = this.colors.band;
    ctx.fillRect(plot.x, top, plot.w, bottom - top);
    ctx.strokeStyle = this.colors.bandEdge;
    ctx.lineWidth = 1;
    ctx.setLineDash([4, 3]);
    ctx.beginPath();
    ctx.moveTo(plot.x, top);
    ctx.lineTo(plot.x + plot.w, top);
    ctx.moveTo(plot.x, bottom);
    ctx.lineTo(plot.x + plot.w, bottom);
    ctx.stroke();
    ctx.setLineDash([]);
  }

  yStep(range) {
    return STEPS_MM.find((s) => range / s <= 3) ?? STEPS_MM[STEPS_MM.length - 1];
  }

  drawGrid(xOf, yOf, plot, tNow, range) {
    const { ctx } = this;
    ctx.strokeStyle = this.colors.grid;
    ctx.lineWidth = 1;
    ctx.beginPath();
    const step = this.yStep(range);
    for (let mm = -Math.floor(range / step) * step; mm <= range + 1e-9; mm += step) {
      const y = Math.round(yOf(mm)) + 0.5;
      ctx.moveTo(plot.x, y);
      ctx.lineTo(plot.x + plot.w, y);
    }
    for (let age = 0; age <= this.windowS; age += TIME_STEP_S) {
      const x = Math.round(xOf(tNow - age)) + 0.5;
      ctx.moveTo(x, plot.y);
      ctx.lineTo(x, plot.y + plot.h);
    }
    ctx.stroke();
    ctx.strokeStyle = this.colors.axis; // the zero line
    ctx.beginPath();
    ctx.moveTo(plot.x, Math.round(yOf(0)) + 0.5);
    ctx.lineTo(plot.x + plot.w, Math.round(yOf(0)) + 0.5);
    ctx.stroke();
  }

  drawSeries(s, xOf, yOf) {
    const { ctx, ring } = this;
    const sign = s.negate ? -1 : 1;
    ctx.strokeStyle = s.color;
    ctx.lineWidth = s.width;
    ctx.lineJoin = "round";
    ctx.setLineDash(s.dash || []);
    ctx.beginPath();
    let penDown = false;
    let tPrev = -Infinity;
    for (let i = 0; i < ring.length; i++) {
      const t = ring.get(this.timeColumn, i);
      const v = ring.get(s.column, i);
      if (Number.isNaN(v) || t - tPrev > GAP_S) penDown = false;
      tPrev = t;
      if (Number.isNaN(v)) continue;
      if (penDown) ctx.lineTo(xOf(t), yOf(sign * v));
      else ctx.moveTo(xOf(t), yOf(sign * v));
      penDown = true;
    }
    ctx.stroke();
    ctx.setLineDash([]);
  }

  drawAxes(xOf, yOf, plot, tNow, range) {
    const { ctx } = this;
    ctx.fillStyle = this.colors.text;
    ctx.font = "11px system-ui, sans-serif";
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    const step = this.yStep(range);
    for (let mm = -Math.floor(range / step) * step; mm <= range + 1e-9; mm += step) {
      const label = mm === 0 ? "0" : `${mm > 0 ? "+" : "−"}${Math.abs(mm)}`;
      ctx.fillText(label, plot.x - 6, yOf(mm));
    }
    ctx.save(); // the unit, written upwards along the y axis
    ctx.translate(10, plot.y + plot.h / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText("mm", 0, 0);
    ctx.restore();
    ctx.textBaseline = "top";
    for (let age = 0; age <= this.windowS; age += TIME_STEP_S) {
      const x = xOf(tNow - age);
      ctx.textAlign = age === 0 ? "right" : age === this.windowS ? "left" : "center";
      ctx.fillText(age === 0 ? "0 s" : `−${age} s`, x, plot.y + plot.h + 4);
    }
    ctx.strokeStyle = this.colors.axis;
    ctx.lineWidth = 1;
    ctx.strokeRect(plot.x + 0.5, plot.y + 0.5, plot.w - 1, plot.h - 1);
  }
}
