// The traces of the path view, drawn through two cached layers (followers, then the front on
// top) so that a 30-minute trace costs a blit per frame instead of a stroke of 90,000 points:
// each layer covers twice the view; new points are appended to it as they come (the dash
// pattern carried on); it is rebuilt when the zoom, size or trace length change, when the view
// moves past the cached margin, after a clear, and every few seconds to trim the oldest points.
import type { RobotModel } from '../robot';
import type { Ring } from '../ring';
import type { Viewport } from '../viewport';

const FRONT = '#1f5bff';
const FOLLOWER = '#d62828';
const DASH = [9, 6];
const DASH_LEN = DASH[0] + DASH[1];
/** A point within this many px of the last one drawn adds nothing. */
const MIN_STEP_PX = 1.5;

interface Layer {
  canvas: HTMLCanvasElement;
  ctx: CanvasRenderingContext2D;
}

interface Tail {
  /** Time of the last point drawn, s; -Infinity before any. */
  t: number;
  x: number;
  y: number;
  /** Path length drawn so far, px (the dash phase). */
  len: number;
}

export class TraceLayers {
  private readonly front: Layer;
  private readonly follow: Layer;
  private key = '';
  private cox = 0;
  private coy = 0;
  private w = 0;
  private h = 0;
  private builtAt = -Infinity;
  private tails: Tail[] = [];
  /** Full rebuilds so far (for tests and the benchmark). */
  rebuilds = 0;

  constructor() {
    this.front = layer();
    this.follow = layer();
  }

  /** Draws the traces of `m` newer than `from` (s) onto `ctx` (CSS px, transform dpr). */
  draw(ctx: CanvasRenderingContext2D, vp: Viewport, dpr: number, m: RobotModel, from: number, traceSeconds: number): void {
    const k = vp.pxPerM;
    const ox = vp.width / 2 - vp.cx * k;
    const oy = vp.height / 2 + vp.cy * k;
    const key = `${m.id}|${m.clears}|${k}|${vp.width}x${vp.height}|${dpr}|${traceSeconds}|${m.traces.length}`;
    // Where the cache's origin lands on screen now: it must still cover the whole view.
    const dx = ox - this.cox;
    const dy = oy - this.coy;
    const covered = dx <= 0 && dy <= 0 && dx + this.w >= vp.width && dy + this.h >= vp.height;
    const period = Math.min(60_000, Math.max(1000, (traceSeconds * 1000) / 30));
    const now = performance.now();
    if (key !== this.key || !covered || now - this.builtAt > period || this.rewound(m)) {
      this.rebuild(vp, dpr, ox, oy, m, from, key, now);
    } else {
      this.append(m, k);
    }
    ctx.save();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    const bx = Math.round((ox - this.cox) * dpr);
    const by = Math.round((oy - this.coy) * dpr);
    ctx.drawImage(this.follow.canvas, bx, by);
    ctx.drawImage(this.front.canvas, bx, by);
    ctx.restore();
  }

  /** A trace whose newest time went back (a restarted robot clock) needs a rebuild. */
  private rewound(m: RobotModel): boolean {
    return m.traces.some((r, i) => {
      const tail = this.tails[i];
      const last = r.last(0);
      return !!tail && last !== undefined && last < tail.t;
    });
  }

  private rebuild(vp: Viewport, dpr: number, ox: number, oy: number, m: RobotModel, from: number, key: string, now: number): void {
    this.rebuilds++;
    this.key = key;
    this.builtAt = now;
    this.w = vp.width * 2;
    this.h = vp.height * 2;
    this.cox = ox + vp.width / 2;
    this.coy = oy + vp.height / 2;
    for (const l of [this.front, this.follow]) {
      const cw = Math.max(1, Math.round(this.w * dpr));
      const ch = Math.max(1, Math.round(this.h * dpr));
      if (l.canvas.width !== cw || l.canvas.height !== ch) {
        l.canvas.width = cw;
        l.canvas.height = ch;
      } else {
        l.ctx.setTransform(1, 0, 0, 1, 0, 0);
        l.ctx.clearRect(0, 0, cw, ch);
      }
      l.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      l.ctx.lineJoin = 'round';
      l.ctx.lineCap = 'round';
    }
    this.tails = m.traces.map(() => ({ t: -Infinity, x: NaN, y: NaN, len: 0 }));
    m.traces.forEach((r, i) => this.stroke(r, i, r.lowerBound(from, 0), vp.pxPerM));
  }

  private append(m: RobotModel, k: number): void {
    m.traces.forEach((r, i) => {
      if (!this.tails[i]) this.tails[i] = { t: -Infinity, x: NaN, y: NaN, len: 0 };
      const t = this.tails[i].t;
      let first = r.lowerBound(t, 0);
      while (first < r.length && r.get(first, 0) <= t) first++;
      if (first < r.length) this.stroke(r, i, first, k);
    });
  }

  /** Strokes ring `r` from record `first` on, continuing module i's tail. */
  private stroke(r: Ring, i: number, first: number, k: number): void {
    const tail = this.tails[i];
    const l = i === 0 ? this.front : this.follow;
    const ctx = l.ctx;
    const { data, start, count } = r.raw();
    const cap = r.capacity;
    const w = r.width;
    let lx = tail.x;
    let ly = tail.y;
    let started = Number.isFinite(lx);
    let drew = false;
    let len = tail.len;
    const startLen = len;
    ctx.beginPath();
    if (started) ctx.moveTo(lx, ly);
    for (let j = first; j < count; j++) {
      let slot = start + j;
      if (slot >= cap) slot -= cap;
      const b = slot * w;
      const sx = this.cox + data[b + 1] * k;
      const sy = this.coy - data[b + 2] * k;
      if (!started) {
        ctx.moveTo(sx, sy);
        started = true;
      } else {
        const ddx = sx - lx;
        const ddy = sy - ly;
        if (Math.abs(ddx) < MIN_STEP_PX && Math.abs(ddy) < MIN_STEP_PX) continue;
        ctx.lineTo(sx, sy);
        len += Math.hypot(ddx, ddy);
        drew = true;
      }
      lx = sx;
      ly = sy;
      tail.t = data[b];
    }
    tail.x = lx;
    tail.y = ly;
    tail.len = len;
    if (!drew) return;
    if (i === 0) {
      ctx.setLineDash([]);
      ctx.strokeStyle = FRONT;
      ctx.lineWidth = 3;
    } else {
      ctx.setLineDash(DASH);
      ctx.lineDashOffset = startLen % DASH_LEN;
      ctx.strokeStyle = FOLLOWER;
      ctx.lineWidth = 2.5;
    }
    ctx.stroke();
  }
}

function layer(): Layer {
  const canvas = document.createElement('canvas');
  const ctx = canvas.getContext('2d');
  if (!ctx) throw new Error('no 2D canvas');
  return { canvas, ctx };
}
