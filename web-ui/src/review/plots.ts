// The review page's time-synced plots (uPlot), one x axis in session seconds for all: each
// joint's measured and desired angle with its error (right axis); v and omega as asked and as
// in force, over bands of the command's source (teleop green, api blue); each module's wheel
// speeds against their commands. The hover cursor is synced across plots; a drag selects a
// time window (all plots zoom, the page fetches it at full resolution), a double click zooms
// out, a click seeks. The shared cursor time is a line over every plot (a DOM element, so a
// playing cursor costs no redraw); events are thin lines on every plot, those of the kinds not
// listed short ticks along the top, at most one of each kind per pixel column however many
// events there are (300,000 when a fault flaps every tick). `destroy()` must be
// called when the plots go: uPlot keeps every plot, with its data, in its global cursor-sync
// group until the plot is destroyed.
import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';
import type { SessionEvent, Track } from '../types';
import { axisStyle, yRange } from '../view/joints';
import { runs, wheelRight } from './columns';
import { KEY_KINDS, markerTimes, timesByKind, type KindTimes } from './events';

const DEG = 180 / Math.PI;
const HEIGHT = 180;
/** An event of a kind not listed: a tick this long (CSS px) down from the plot's top. */
const TICK_PX = 8;
/** A listed kind (not a mark or an e-stop) with more events in view than one per this many
 * pixel columns is drawn as ticks twice as long, not lines: a fault flapping at the control
 * rate would paint the whole plot over, hiding the data it is about. */
const DENSE_EVERY_PX = 8;
/** The plots' cursor-sync group (uPlot keeps every plot in it until the plot is destroyed). */
const SYNC_KEY = 'msmr-review';
export const SOURCE_COLOURS: Record<string, string> = { teleop: 'rgba(31, 191, 74, 0.22)', api: 'rgba(43, 140, 255, 0.26)' };
const EVENT_COLOURS: Record<string, string> = {
  estop: '#ff3b3b',
  fault: '#ff7a00',
  watchdog: '#ffb000',
  mark: '#ff66c4',
  mode: '#6e7681',
};

export interface PlotHooks {
  seek(s: number): void;
  /** A window selected (s), or null to show the whole session. */
  zoom(range: { min: number; max: number } | null): void;
}

interface Plot {
  u: uPlot;
  host: HTMLElement;
  cursor: HTMLElement;
  kind: string;
}

type Col = (number | null)[];

const deg = (c: ArrayLike<number | null> | undefined, n: number): Col => {
  const out: Col = new Array(n);
  for (let i = 0; i < n; i++) {
    const v = c?.[i];
    out[i] = typeof v === 'number' ? v * DEG : null;
  }
  return out;
};
const same = (c: ArrayLike<number | null> | undefined, n: number): Col => {
  const out: Col = new Array(n);
  for (let i = 0; i < n; i++) {
    const v = c?.[i];
    out[i] = typeof v === 'number' ? v : null;
  }
  return out;
};

export class ReviewPlots {
  private plots: Plot[] = [];
  private xs: number[] = [];
  private bands: { from: number; to: number; colour: string }[] = [];
  private events: KindTimes[] = [];
  /** What `events` was made from (setData is called again at every window fetched). */
  private eventSource: { events: readonly SessionEvent[]; originNs: number } | undefined;
  /** The kinds drawn in full (undefined: all). */
  private shownKinds: ReadonlySet<string> | undefined;
  /** Event lines and ticks in the last plot drawn (tests: bounded however many events). */
  eventLinesDrawn = 0;
  /** Of those, the lines drawn over the plot's full height (tests). */
  eventLinesFull = 0;
  private range: { min: number; max: number } | undefined;
  private cursorS = 0;
  private shape = '';
  private span = { min: 0, max: 1 };
  private readonly resizer: ResizeObserver;
  private destroyed = false;

  constructor(
    private readonly root: HTMLElement,
    private readonly hooks: PlotHooks,
  ) {
    this.resizer = new ResizeObserver(() => this.resize());
    this.resizer.observe(root);
  }

  /** Destroys every plot (out of the sync group, its data with it); data set afterwards, by
   * an answer that arrives late, builds nothing. */
  destroy(): void {
    this.destroyed = true;
    this.resizer.disconnect();
    for (const p of this.plots) p.u.destroy();
    this.plots = [];
    this.shape = '';
    this.root.replaceChildren();
  }

  /** The plots' data: every column of `track`, x in s since `originNs`; `span` is the whole
   * session (s), shown when no window is selected. */
  setData(track: Track, originNs: number, span: { min: number; max: number }, events: readonly SessionEvent[]): void {
    if (this.destroyed) return;
    const n = track.t_ns.length;
    this.span = span;
    this.xs = track.t_ns.map((t) => (t - originNs) / 1e9);
    const srcRuns = runs(track.source ?? []);
    this.bands = srcRuns
      .filter((r) => SOURCE_COLOURS[r.value])
      .map((r) => ({ from: this.xs[r.from], to: this.xs[Math.min(r.to + 1, n - 1)], colour: SOURCE_COLOURS[r.value] }));
    if (this.eventSource?.events !== events || this.eventSource.originNs !== originNs) {
      this.events = timesByKind(events, originNs);
      this.eventSource = { events, originNs };
    }
    const joints = track.joint_angle?.length ?? 0;
    const modules = track.x?.length ?? 0;
    const shape = `${joints}|${modules}`;
    if (shape !== this.shape) this.build(joints, modules);
    this.shape = shape;
    const x = this.xs;
    const sets: Col[][] = [];
    for (let j = 0; j < joints; j++)
      sets.push([x, deg(track.joint_angle[j], n), deg(track.joint_desired?.[j], n), deg(track.joint_error?.[j], n)]);
    sets.push([x, same(track.asked_v, n), same(track.cmd_v, n)]);
    sets.push([x, same(track.asked_omega, n), same(track.cmd_omega, n)]);
    const wheels = wheelRight(track);
    for (let m = 0; m < modules; m++)
      sets.push([x, same(wheels[m], n), same(track.wheel_cmd_right?.[m], n), same(track.wheel_left?.[m], n), same(track.wheel_cmd_left?.[m], n)]);
    this.plots.forEach((p, k) => {
      p.u.batch(() => {
        p.u.setData(sets[k] as uPlot.AlignedData, false);
        this.applyRange(p.u);
      });
    });
    this.placeCursors();
  }

  /** The window shown (s), or undefined for the whole session. */
  get window(): { min: number; max: number } | undefined {
    return this.range;
  }

  setRange(range: { min: number; max: number } | undefined): void {
    this.range = range;
    for (const p of this.plots) this.applyRange(p.u);
    this.placeCursors();
  }

  /** The kinds drawn as lines over the plot; the others are ticks along its top. */
  setShownKinds(kinds: ReadonlySet<string>): void {
    this.shownKinds = kinds;
    for (const p of this.plots) p.u.redraw(false, false);
  }

  setCursor(s: number): void {
    this.cursorS = s;
    this.placeCursors();
  }

  /** The plots' width in CSS px (for how many rows to ask). */
  get plotWidth(): number {
    return this.plots[0]?.u.bbox.width ? this.plots[0].u.bbox.width / devicePixelRatio : 800;
  }

  /** Plot data for tests: the series of plot `kind` (e.g. 'joint-0'), by label. */
  series(kind: string): Record<string, (number | null)[]> | undefined {
    const p = this.plots.find((q) => q.kind === kind);
    if (!p) return undefined;
    const out: Record<string, (number | null)[]> = {};
    p.u.series.forEach((s, i) => {
      if (i > 0) out[String(s.label)] = p.u.data[i] as (number | null)[];
    });
    return out;
  }

  kinds(): string[] {
    return this.plots.map((p) => p.kind);
  }

  private applyRange(u: uPlot): void {
    const r = this.range ?? this.span;
    if (r.max > r.min) u.setScale('x', { min: r.min, max: r.max });
  }

  private placeCursors(): void {
    for (const p of this.plots) {
      const x = p.u.valToPos(this.cursorS, 'x');
      const inside = Number.isFinite(x) && x >= 0 && x <= p.u.over.clientWidth;
      p.cursor.classList.toggle('hidden', !inside);
      if (inside) p.cursor.style.transform = `translateX(${x.toFixed(1)}px)`;
    }
  }

  private build(joints: number, modules: number): void {
    for (const p of this.plots) p.u.destroy();
    this.plots = [];
    this.root.replaceChildren();
    for (let j = 0; j < joints; j++)
      this.add(`joint-${j}`, `Joint ${j} (module ${j} → ${j + 1}): angle (°), error (°, right)`, [
        { label: 'measured', stroke: '#ffffff', width: 2 },
        { label: 'desired', stroke: '#4d8dff', width: 2, dash: [6, 4] },
        { label: 'error', stroke: '#ffb000', width: 1.5, scale: 'err' },
      ], true);
    this.add('v', 'Forward speed v (m/s): asked vs in force; bands: source (teleop green, api blue)', [
      { label: 'asked v', stroke: '#9aa5b1', width: 1.5, dash: [5, 4] },
      { label: 'in force v', stroke: '#ffffff', width: 2 },
    ]);
    this.add('omega', 'Turn rate ω (rad/s): asked vs in force; bands: source', [
      { label: 'asked ω', stroke: '#9aa5b1', width: 1.5, dash: [5, 4] },
      { label: 'in force ω', stroke: '#ffffff', width: 2 },
    ]);
    for (let m = 0; m < modules; m++)
      this.add(`wheels-${m}`, `Module ${m} wheels (rad/s): measured vs commanded`, [
        { label: 'right', stroke: '#ffffff', width: 1.5 },
        { label: 'right cmd', stroke: '#ffffff', width: 1, dash: [4, 4] },
        { label: 'left', stroke: '#40c4ff', width: 1.5 },
        { label: 'left cmd', stroke: '#40c4ff', width: 1, dash: [4, 4] },
      ]);
    this.resize();
  }

  private add(kind: string, title: string, series: uPlot.Series[], errAxis = false): void {
    const host = document.createElement('div');
    host.className = 'plot review-plot';
    host.dataset.plot = kind;
    this.root.append(host);
    const axes: uPlot.Axis[] = [
      { ...axisStyle(), values: (_u, ticks) => ticks.map((t) => fmtAxis(t, ticks.length > 1 ? ticks[1] - ticks[0] : 1)) },
      { ...axisStyle(), space: 18, size: 58 },
    ];
    const scales: uPlot.Scales = { x: { time: false }, y: { auto: true, range: yRange(kind.startsWith('joint') ? 2 : 0.05) } };
    if (errAxis) {
      axes.push({ ...axisStyle(), stroke: '#ffb000', scale: 'err', side: 1, grid: { show: false }, space: 18, size: 58 });
      scales.err = { auto: true, range: yRange(0.5) };
    }
    let downX = NaN;
    const u = new uPlot(
      {
        title,
        width: Math.max(300, this.root.clientWidth),
        height: HEIGHT,
        scales,
        axes,
        legend: { show: true, live: true },
        cursor: {
          sync: { key: SYNC_KEY, setSeries: false },
          drag: { x: true, y: false, setScale: false },
          points: { show: false },
        },
        series: [{ label: 's', value: (_u, v) => (v == null ? '—' : v.toFixed(3)) }, ...series],
        hooks: {
          drawClear: [(u) => this.drawBands(u)],
          draw: [(u) => this.drawEvents(u)],
          setSelect: [
            (u) => {
              if (u.select.width < 3) return;
              const min = u.posToVal(u.select.left, 'x');
              const max = u.posToVal(u.select.left + u.select.width, 'x');
              u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
              if (max > min) this.hooks.zoom({ min, max });
            },
          ],
        },
      },
      [this.xs, ...series.map(() => [])] as unknown as uPlot.AlignedData,
      host,
    );
    const cursor = document.createElement('div');
    cursor.className = 'time-cursor hidden';
    u.over.append(cursor);
    u.over.addEventListener('mousedown', (e) => (downX = e.offsetX));
    u.over.addEventListener('mouseup', (e) => {
      if (Math.abs(e.offsetX - downX) < 3) this.hooks.seek(u.posToVal(e.offsetX, 'x'));
      downX = NaN;
    });
    u.over.addEventListener('dblclick', () => this.hooks.zoom(null));
    this.plots.push({ u, host, cursor, kind });
  }

  private drawBands(u: uPlot): void {
    if (!this.bands.length || !(u.root.parentElement?.dataset.plot === 'v' || u.root.parentElement?.dataset.plot === 'omega')) return;
    const { left, top, width, height } = u.bbox;
    const ctx = u.ctx;
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, width, height);
    ctx.clip();
    for (const b of this.bands) {
      const x0 = u.valToPos(b.from, 'x', true);
      const x1 = u.valToPos(b.to, 'x', true);
      if (x1 < left || x0 > left + width) continue;
      ctx.fillStyle = b.colour;
      ctx.fillRect(x0, top, Math.max(1, x1 - x0), height);
    }
    ctx.restore();
  }

  /** Each kind's events in the window shown, one line (a tick for a kind not listed) per
   * pixel column at most, a path per kind; the key kinds last, over the others. */
  private drawEvents(u: uPlot): void {
    this.eventLinesDrawn = 0;
    this.eventLinesFull = 0;
    const { min, max } = u.scales.x;
    if (!this.events.length || min === undefined || max === undefined) return;
    const { left, top, width, height } = u.bbox;
    const ctx = u.ctx;
    ctx.save();
    ctx.lineWidth = Math.max(1, devicePixelRatio);
    for (const { kind, s } of this.events) {
      const listed = !this.shownKinds || this.shownKinds.has(kind);
      const times = markerTimes(s, min, max, (max - min) / width);
      const dense = listed && !KEY_KINDS.includes(kind) && times.length * DENSE_EVERY_PX * devicePixelRatio > width;
      const full = listed && !dense;
      const bottom = top + (full ? height : TICK_PX * devicePixelRatio * (dense ? 2 : 1));
      ctx.strokeStyle = EVENT_COLOURS[kind] ?? '#8b98a8';
      ctx.beginPath();
      for (const t of times) {
        const x = Math.round(u.valToPos(t, 'x', true)) + 0.5;
        if (x < left || x > left + width) continue;
        ctx.moveTo(x, top);
        ctx.lineTo(x, bottom);
        this.eventLinesDrawn++;
        if (full) this.eventLinesFull++;
      }
      ctx.stroke();
    }
    ctx.restore();
  }

  private resize(): void {
    const w = Math.max(300, Math.floor(this.root.clientWidth));
    for (const p of this.plots) if (p.u.width !== w) p.u.setSize({ width: w, height: HEIGHT });
    this.placeCursors();
  }
}

/** How many plots the cursor-sync group holds (tests: destroyed plots leave it). */
export function syncedPlots(): number {
  return uPlot.sync(SYNC_KEY).plots.length;
}

/** A tick of session time: s below a minute, m:ss (h:mm:ss) above, with decimals when the
 * ticks are closer than a second. */
function fmtAxis(s: number, step: number): string {
  const dec = step >= 1 ? 0 : step >= 0.1 ? 1 : 2;
  const a = Math.abs(s);
  if (a < 60) return `${s.toFixed(dec)}s`;
  const sec = (a % 60).toFixed(dec).padStart(dec ? 3 + dec : 2, '0');
  const m = Math.floor(a / 60) % 60;
  const h = Math.floor(a / 3600);
  return `${s < 0 ? '-' : ''}${h ? `${h}:${String(m).padStart(2, '0')}` : m}:${sec}`;
}
