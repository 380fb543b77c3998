// The leader-follower panel: for each yaw joint, a gauge of its angle against the stop
// (±joint_max, red beyond the turn limit's steady angle), the desired angle, the PID terms in
// numbers, and two uPlot time series over the last 30 s: measured vs desired angle with the
// error, and the PID terms (p, i, d, output). Plots refresh at a few Hz, not per state.
import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';
import { HISTORY_S, type RobotModel } from '../robot';
import { setStyle, setText } from './dom';

const DEG = 180 / Math.PI;

interface JointView {
  root: HTMLElement;
  needle: HTMLElement;
  desired: HTMLElement;
  limits: HTMLElement[];
  zones: HTMLElement[];
  scaleMax: HTMLElement;
  scaleMin: HTMLElement;
  readout: HTMLElement;
  terms: HTMLElement;
  angle: uPlot;
  pid: uPlot;
  buf: Float64Array[];
}

function el<K extends keyof HTMLElementTagNameMap>(tag: K, cls?: string, text?: string): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

const fmt = (x: number | undefined, digits = 2) => (x === undefined || !Number.isFinite(x) ? '—' : x.toFixed(digits));

/** A y range that never collapses: at least ±minHalf around the data's middle, padded. */
export function yRange(minHalf: number): uPlot.Range.Function {
  return (_u, min, max) => {
    if (!Number.isFinite(min) || !Number.isFinite(max)) return [-minHalf, minHalf];
    const mid = (min + max) / 2;
    const half = Math.max(minHalf, ((max - min) / 2) * 1.1);
    return [mid - half, mid + half];
  };
}

export function axisStyle(): uPlot.Axis {
  return {
    stroke: '#c9d1d9',
    grid: { stroke: '#2a323c', width: 1 },
    ticks: { stroke: '#2a323c', width: 1 },
    font: '12px system-ui, sans-serif',
  };
}

export class JointsPanel {
  private views: JointView[] = [];
  private lastDraw = 0;
  jointMax = Math.PI / 4;
  /** Each joint's steady angle at the turn limit (rad), or empty when unknown. */
  turnLimit: number[] = [];

  constructor(private readonly root: HTMLElement) {
    new ResizeObserver(() => this.resize()).observe(root);
  }

  /** Rebuilds for `n` joints (a new robot or chain). */
  setJointCount(n: number): void {
    if (n === this.views.length) return;
    for (const v of this.views) {
      v.angle.destroy();
      v.pid.destroy();
    }
    this.views = [];
    this.root.replaceChildren();
    for (let i = 0; i < n; i++) this.views.push(this.build(i));
    this.resize();
    this.layoutGauges();
  }

  setLimits(jointMax: number, turnLimit: number[]): void {
    const jm = jointMax > 0 ? jointMax : Math.PI / 4;
    if (jm === this.jointMax && turnLimit.length === this.turnLimit.length && turnLimit.every((x, i) => x === this.turnLimit[i])) return;
    this.jointMax = jm;
    this.turnLimit = turnLimit;
    this.layoutGauges();
  }

  private build(i: number): JointView {
    const root = el('div', 'joint');
    root.dataset.joint = String(i);
    const side = el('div', 'joint-side');
    side.append(el('div', 'joint-title', `Joint ${i} (module ${i} → ${i + 1})`));
    const readout = el('div', 'joint-readout', '—');
    const gauge = el('div', 'gauge');
    const zones = [el('div', 'zone'), el('div', 'zone')];
    const limits = [el('div', 'limit'), el('div', 'limit')];
    const centre = el('div', 'tick');
    centre.style.left = '50%';
    const desired = el('div', 'desired');
    const needle = el('div', 'needle');
    gauge.append(...zones, centre, ...limits, desired, needle);
    const scale = el('div', 'gauge-scale');
    const scaleMin = el('span', '', '−45° stop');
    const scaleMax = el('span', '', '+45° stop');
    scale.append(scaleMin, el('span', '', '0°'), scaleMax);
    const terms = el('div', 'terms');
    side.append(readout, gauge, scale, terms);
    const plotA = el('div', 'plot');
    const plotB = el('div', 'plot');
    root.append(side, plotA, plotB);
    this.root.append(root);
    const x: uPlot.Scale = { time: false };
    const angle = new uPlot(
      {
        title: 'Joint angle (°)',
        width: 300,
        height: 150,
        scales: { x, y: { auto: true, range: yRange(2) } },
        legend: { show: true, live: false },
        cursor: { show: false },
        axes: [this.timeAxis(), { ...axisStyle(), space: 18, size: 58 }],
        series: [
          {},
          { label: 'measured', stroke: '#ffffff', width: 2 },
          { label: 'desired', stroke: '#4d8dff', width: 2, dash: [6, 4] },
          { label: 'error', stroke: '#ffb000', width: 1.5 },
        ],
      },
      [[], [], [], []],
      plotA,
    );
    const pid = new uPlot(
      {
        title: 'PID terms (rad/s)',
        width: 300,
        height: 150,
        scales: { x: { time: false }, y: { auto: true, range: yRange(0.05) } },
        legend: { show: true, live: false },
        cursor: { show: false },
        axes: [this.timeAxis(), { ...axisStyle(), space: 18, size: 58 }],
        series: [
          {},
          { label: 'p', stroke: '#ff6b6b', width: 1.5 },
          { label: 'i', stroke: '#51cf66', width: 1.5 },
          { label: 'd', stroke: '#cc8cff', width: 1.5 },
          { label: 'output', stroke: '#ffffff', width: 2 },
        ],
      },
      [[], [], [], [], []],
      plotB,
    );
    return { root, needle, desired, limits, zones, scaleMax, scaleMin, readout, terms, angle, pid, buf: [] };
  }

  private tNow: number | undefined;

  /** The x axis: ticks every 5 s back from now, labelled relative to now. */
  private timeAxis(): uPlot.Axis {
    return {
      ...axisStyle(),
      splits: (u) => {
        const step = u.width < 420 ? 10 : 5;
        return Array.from({ length: HISTORY_S / step + 1 }, (_, k) => (this.tNow ?? 0) - HISTORY_S + step * k);
      },
      values: (_u, ticks) => ticks.map((t) => `${Math.round(t - (this.tNow ?? 0))}s`),
    };
  }

  private resize(): void {
    for (const v of this.views) {
      for (const [p, host] of [
        [v.angle, v.root.children[1]],
        [v.pid, v.root.children[2]],
      ] as const) {
        const w = Math.max(160, Math.floor((host as HTMLElement).clientWidth));
        p.setSize({ width: w, height: 150 });
      }
    }
  }

  private pos(rad: number): string {
    const f = 0.5 + Math.max(-1, Math.min(1, rad / this.jointMax)) / 2;
    return `${(f * 100).toFixed(2)}%`;
  }

  private layoutGauges(): void {
    const stopDeg = (this.jointMax * DEG).toFixed(0);
    this.views.forEach((v, i) => {
      v.scaleMin.textContent = `−${stopDeg}° stop`;
      v.scaleMax.textContent = `+${stopDeg}° stop`;
      const lim = this.turnLimit[i];
      const show = lim !== undefined && Number.isFinite(lim) && lim > 0 && lim < this.jointMax;
      v.limits.forEach((l, k) => {
        l.classList.toggle('hidden', !show);
        if (show) l.style.left = this.pos(k === 0 ? -lim : lim);
      });
      v.zones.forEach((z, k) => {
        z.classList.toggle('hidden', !show);
        if (!show) return;
        const edge = parseFloat(this.pos(lim));
        if (k === 0) {
          z.style.left = '0%';
          z.style.width = `${100 - edge}%`;
        } else {
          z.style.left = `${edge}%`;
          z.style.width = `${100 - edge}%`;
        }
      });
      v.root.title = show
        ? `amber lines: the steady joint angle at the turn limit (±${(lim * DEG).toFixed(1)}°); red: beyond it, toward the stop`
        : '';
    });
  }

  /** Per state: the gauges and numbers (cheap). Plots at most every `plotMs`. */
  update(m: RobotModel, nowMs: number, plotMs = 100): void {
    const s = m.state;
    if (!s) return;
    this.setJointCount(s.joints.length);
    s.joints.forEach((j, i) => {
      const v = this.views[i];
      setStyle(v.needle, 'left', this.pos(j.angle));
      setStyle(v.desired, 'left', this.pos(j.desired));
      const near = Math.abs(j.angle) > 0.9 * this.jointMax;
      setText(v.readout, `angle ${fmt(j.angle * DEG, 1)}°   desired ${fmt(j.desired * DEG, 1)}°   error ${fmt(j.error * DEG, 2)}°`);
      v.readout.classList.toggle('msg', true);
      v.readout.classList.toggle('err', near);
      const t = j.terms;
      const key = t ? `${fmt(t.p, 4)}|${fmt(t.i, 4)}|${fmt(t.d, 4)}|${fmt(t.output, 4)}` : '-';
      if (v.terms.dataset.key === key) return;
      v.terms.dataset.key = key;
      v.terms.replaceChildren(
        ...(t
          ? [
              ['p', t.p],
              ['i', t.i],
              ['d', t.d],
              ['output', t.output],
            ].flatMap(([k, x]) => [el('span', '', String(k)), el('span', '', `${fmt(x as number, 4)} rad/s`)])
          : [el('span', '', 'PID terms not reported')]),
      );
    });
    if (nowMs - this.lastDraw < plotMs) return;
    this.lastDraw = nowMs;
    this.drawPlots(m);
  }

  private drawPlots(m: RobotModel): void {
    const tNow = m.now;
    this.tNow = tNow;
    m.joints.forEach((ring, i) => {
      const v = this.views[i];
      if (!v) return;
      const start = ring.lowerBound(tNow - HISTORY_S, 0);
      const n = ring.length - start;
      if (v.buf.length === 0 || v.buf[0].length !== n) v.buf = Array.from({ length: 8 }, () => new Float64Array(n));
      for (let k = 0; k < n; k++) {
        v.buf[0][k] = ring.get(start + k, 0);
        v.buf[1][k] = ring.get(start + k, 1) * DEG;
        v.buf[2][k] = ring.get(start + k, 2) * DEG;
        v.buf[3][k] = ring.get(start + k, 3) * DEG;
        v.buf[4][k] = ring.get(start + k, 4);
        v.buf[5][k] = ring.get(start + k, 5);
        v.buf[6][k] = ring.get(start + k, 6);
        v.buf[7][k] = ring.get(start + k, 7);
      }
      const b = v.buf as unknown as number[][];
      v.angle.batch(() => {
        v.angle.setData([b[0], b[1], b[2], b[3]]);
        v.angle.setScale('x', { min: tNow - HISTORY_S, max: tNow });
      });
      v.pid.batch(() => {
        v.pid.setData([b[0], b[4], b[5], b[6], b[7]]);
        v.pid.setScale('x', { min: tNow - HISTORY_S, max: tNow });
      });
    });
  }
}
