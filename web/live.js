// The live view: buffers telemetry frames (last 30 s) and redraws the strip charts and the
// readouts on requestAnimationFrame, only when something new arrived.

import { AXES } from "./axes.js";
import { RingBuffer } from "./ring.js";
import { StripChart } from "./stripchart.js";

const WINDOW_S = 30;
const CAPACITY = 1024; // rows; > 30 s at 25 Hz (decimate=2 of the 50 Hz loop)
const STALE_MS = 1000; // no frame for this long: readouts are marked stale

// The residual (a_error_mm) is the tracker sample plus the couch position *when that sample
// was taken*, not the couch now (the sample is older by the tracker's delay). The chart draws
// that same couch position, error − target, negated: perfect compensation overlays the target
// exactly, and the gap between the two curves is the residual drawn below them.
const couchAtSample = (axis) => `${axis}_couch_at_sample_mm`;

function seriesOf(axis) {
  return [
    { column: `${axis}_target_mm`, colorVar: "--c-target", width: 2 },
    { column: couchAtSample(axis), colorVar: "--c-couch", width: 2, negate: true },
    { column: `${axis}_predicted_mm`, colorVar: "--c-prediction", width: 1.5, dash: [6, 4] },
    { column: `${axis}_error_mm`, colorVar: "--c-residual", width: 2.5 },
  ];
}

export class LiveView {
  constructor(readouts) {
    this.readouts = readouts;
    const columns = ["t", "beam_on", ...AXES.flatMap((a) => seriesOf(a).map((s) => s.column))];
    this.ring = new RingBuffer(CAPACITY, columns);
    this.charts = AXES.map(
      (axis) => new StripChart(document.getElementById(`chart-${axis}`), this.ring, seriesOf(axis), { windowS: WINDOW_S }),
    );
    this.latest = null; // newest frame not yet shown
    this.lastFrameAt = -Infinity; // performance.now() ms
    this.dirty = true;
    this.raf = 0;
    this.resizeObserver = new ResizeObserver(() => {
      this.dirty = true;
    });
    for (const chart of this.charts) this.resizeObserver.observe(chart.canvas);
  }

  push(frame) {
    if (frame.t < this.ring.last("t")) this.ring.clear(); // the loop's clock restarted
    const row = { ...frame };
    for (const axis of AXES) {
      const target = frame[`${axis}_target_mm`];
      const error = frame[`${axis}_error_mm`];
      row[couchAtSample(axis)] = target == null || error == null ? null : error - target;
    }
    this.ring.push(row);
    this.latest = frame;
    this.lastFrameAt = performance.now();
    this.dirty = true;
  }

  setThreshold(mm) {
    for (const chart of this.charts) chart.setThreshold(mm);
    this.dirty = true;
  }

  start() {
    const tick = () => {
      this.raf = requestAnimationFrame(tick);
      if (this.latest) {
        this.readouts.showFrame(this.latest);
        this.latest = null;
      }
      this.readouts.setStale(performance.now() - this.lastFrameAt > STALE_MS);
      if (this.dirty) {
        this.dirty = false;
        for (const chart of this.charts) chart.draw();
      }
    };
    this.raf = requestAnimationFrame(tick);
  }

  stop() {
    cancelAnimationFrame(this.raf);
    this.ring.clear();
    this.latest = null;
    this.lastFrameAt = -Infinity;
    this.dirty = true;
    this.readouts.reset();
  }
}
