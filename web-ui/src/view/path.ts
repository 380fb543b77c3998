// The live path view: a HiDPI-aware Canvas 2D drawing, to scale, of the chain (each module's
// body and wheels from RobotInfo.geometry, each yaw joint), the front module's trace solid blue
// and every follower's dashed red, the operator's marks, a metric grid and a scale bar. Wheel
// and pinch zoom about the pointer, drag to pan (which leaves follow mode), follow or fixed
// view, trace length and clear. Draws only when something changed, on animation frames.
import { jointPosition, moduleShape, type Pt } from '../chain';
import type { RobotModel } from '../robot';
import { Ring } from '../ring';
import type { Geometry, MarkAnswer } from '../types';
import { formatLength, niceStep, Viewport } from '../viewport';
import { TraceLayers } from './tracelayer';

const BG = '#f4f6f8';
const FRONT = '#1f5bff';
const FOLLOWER = '#d62828';
const MARK = '#b00070';

export class PathView {
  readonly viewport = new Viewport();
  private readonly ctx: CanvasRenderingContext2D;
  private model: RobotModel | undefined;
  private geometry: Geometry;
  private marks: MarkAnswer[] = [];
  private preview: Pt[][] | undefined;
  readonly traceLayers = new TraceLayers();
  private dirty = true;
  private drawnVersion = -1;
  private raf = 0;
  private dpr = 1;
  follow = true;
  traceSeconds = 600;
  /** Told when a drag turns follow mode off. */
  onFollowChange: (on: boolean) => void = () => {};
  /** The last draws' durations, ms (for the benchmark and the debug hook). */
  readonly frameTimes = new Ring(600, 1);
  private readonly pointers = new Map<number, { x: number; y: number }>();
  private fittedOnce = false;
  /** When the chain was first drawn (performance clock), for the benchmark. */
  firstChainAt: number | undefined;

  constructor(
    private readonly canvas: HTMLCanvasElement,
    geometry: Geometry,
  ) {
    const ctx = canvas.getContext('2d', { alpha: false });
    if (!ctx) throw new Error('no 2D canvas');
    this.ctx = ctx;
    this.geometry = geometry;
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
    this.bindInput();
    const loop = () => {
      this.raf = requestAnimationFrame(loop);
      if (this.dirty || (this.model && this.model.version !== this.drawnVersion)) this.draw();
    };
    this.raf = requestAnimationFrame(loop);
  }

  setModel(model: RobotModel | undefined, geometry: Geometry): void {
    if (model !== this.model) this.fittedOnce = false;
    this.model = model;
    this.geometry = geometry;
    this.dirty = true;
  }

  setMarks(marks: MarkAnswer[]): void {
    this.marks = marks;
    this.dirty = true;
  }

  /** The chain's predicted paths over the next seconds (one polyline per module), or none. */
  setPreview(paths: Pt[][] | undefined): void {
    if (paths === this.preview) return;
    this.preview = paths;
    this.dirty = true;
  }

  /** Whether a preview is being drawn (for tests). */
  hasPreview(): boolean {
    return (this.preview?.length ?? 0) > 0;
  }

  setFollow(on: boolean): void {
    this.follow = on;
    this.dirty = true;
  }

  setTraceSeconds(s: number): void {
    this.traceSeconds = s;
    this.dirty = true;
  }

  invalidate(): void {
    this.dirty = true;
  }

  zoom(factor: number): void {
    this.viewport.zoomAt(this.viewport.width / 2, this.viewport.height / 2, factor);
    this.dirty = true;
  }

  /** Fits the visible trace and the chain in the view. */
  fit(): void {
    const m = this.model;
    if (!m?.state) return;
    let x0 = Infinity;
    let y0 = Infinity;
    let x1 = -Infinity;
    let y1 = -Infinity;
    const add = (x: number, y: number) => {
      x0 = Math.min(x0, x);
      y0 = Math.min(y0, y);
      x1 = Math.max(x1, x);
      y1 = Math.max(y1, y);
    };
    const from = m.now - this.traceSeconds;
    for (const r of m.traces) for (let i = r.lowerBound(from, 0); i < r.length; i++) add(r.get(i, 1), r.get(i, 2));
    const pad = this.geometry.w;
    for (const mod of m.state.modules) {
      add(mod.x - pad, mod.y - pad);
      add(mod.x + pad, mod.y + pad);
    }
    this.viewport.fit(x0, y0, x1, y1);
    this.dirty = true;
  }

  /** Fits the world box [x0, x1] x [y0, y1] (m) and keeps it: the first chain drawn does not
   * re-centre the view (the review page shows a whole session's path). */
  fitBox(x0: number, y0: number, x1: number, y1: number): void {
    if (![x0, y0, x1, y1].every(Number.isFinite)) return;
    this.fittedOnce = true;
    this.viewport.fit(x0 - this.geometry.w, y0 - this.geometry.w, x1 + this.geometry.w, y1 + this.geometry.w);
    this.dirty = true;
  }

  destroy(): void {
    cancelAnimationFrame(this.raf);
  }

  private resize(): void {
    const r = this.canvas.getBoundingClientRect();
    this.dpr = Math.max(1, window.devicePixelRatio || 1);
    this.canvas.width = Math.max(1, Math.round(r.width * this.dpr));
    this.canvas.height = Math.max(1, Math.round(r.height * this.dpr));
    this.viewport.resize(r.width, r.height);
    this.dirty = true;
  }

  private bindInput(): void {
    const c = this.canvas;
    c.addEventListener(
      'wheel',
      (e) => {
        e.preventDefault();
        const r = c.getBoundingClientRect();
        const scale = e.deltaMode === 1 ? 40 : e.deltaMode === 2 ? 400 : 1;
        this.viewport.zoomAt(e.clientX - r.left, e.clientY - r.top, Math.exp(-e.deltaY * scale * 0.0015));
        if (this.follow) this.keepFollowing(e.clientX - r.left, e.clientY - r.top);
        this.dirty = true;
      },
      { passive: false },
    );
    c.addEventListener('pointerdown', (e) => {
      const r = c.getBoundingClientRect();
      this.pointers.set(e.pointerId, { x: e.clientX - r.left, y: e.clientY - r.top });
      c.setPointerCapture(e.pointerId);
      c.classList.add('dragging');
    });
    c.addEventListener('pointermove', (e) => {
      const prev = this.pointers.get(e.pointerId);
      if (!prev) return;
      const r = c.getBoundingClientRect();
      const now = { x: e.clientX - r.left, y: e.clientY - r.top };
      if (this.pointers.size === 1) {
        if (now.x !== prev.x || now.y !== prev.y) {
          if (this.follow) {
            this.follow = false;
            this.onFollowChange(false);
          }
          this.viewport.pan(now.x - prev.x, now.y - prev.y);
        }
      } else if (this.pointers.size === 2) {
        const other = [...this.pointers.entries()].find(([id]) => id !== e.pointerId)![1];
        const d0 = Math.hypot(prev.x - other.x, prev.y - other.y);
        const d1 = Math.hypot(now.x - other.x, now.y - other.y);
        const mx = (now.x + other.x) / 2;
        const my = (now.y + other.y) / 2;
        if (d0 > 4) this.viewport.zoomAt(mx, my, d1 / d0);
        this.viewport.pan((now.x - prev.x) / 2, (now.y - prev.y) / 2);
      }
      this.pointers.set(e.pointerId, now);
      this.dirty = true;
    });
    const up = (e: PointerEvent) => {
      this.pointers.delete(e.pointerId);
      if (this.pointers.size === 0) c.classList.remove('dragging');
    };
    c.addEventListener('pointerup', up);
    c.addEventListener('pointercancel', up);
    c.addEventListener('lostpointercapture', up);
    c.addEventListener('dblclick', () => this.fit());
  }

  /** In follow mode a wheel zoom keeps the robot centred rather than the pointer. */
  private keepFollowing(_px: number, _py: number): void {
    const s = this.model?.state?.modules[0];
    if (s) this.viewport.centreOn(s.x, s.y);
  }

  draw(): void {
    const t0 = performance.now();
    this.dirty = false;
    const m = this.model;
    this.drawnVersion = m?.version ?? -1;
    const ctx = this.ctx;
    const vp = this.viewport;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.fillStyle = BG;
    ctx.fillRect(0, 0, vp.width, vp.height);
    const front = m?.state?.modules[0];
    if (front && !this.fittedOnce) {
      this.fittedOnce = true;
      vp.pxPerM = Math.max(vp.pxPerM, 50);
      vp.centreOn(front.x, front.y);
    }
    if (front && this.follow) vp.centreOn(front.x, front.y);
    this.drawGrid();
    if (m) this.drawTraces(m);
    this.drawPreview();
    if (m?.state) {
      this.drawChain(m);
      this.firstChainAt ??= performance.now();
    }
    // Over the chain: a mark is made at the front module's centre, which covers it.
    this.drawMarks();
    this.drawScaleBar();
    if (!m?.state) {
      ctx.fillStyle = '#333';
      ctx.font = '600 20px system-ui, sans-serif';
      ctx.textAlign = 'center';
      ctx.fillText(m ? 'Waiting for telemetry…' : 'Pick a robot', vp.width / 2, vp.height / 2);
      ctx.textAlign = 'start';
    }
    this.frameTimes.push(performance.now() - t0);
  }

  private drawGrid(): void {
    const ctx = this.ctx;
    const vp = this.viewport;
    const step = niceStep(vp.pxPerM, 110);
    const { x0, y0, x1, y1 } = vp.visible();
    ctx.lineWidth = 1;
    ctx.strokeStyle = '#d5dbe1';
    ctx.beginPath();
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const [sx] = vp.toScreen(x, 0);
      ctx.moveTo(Math.round(sx) + 0.5, 0);
      ctx.lineTo(Math.round(sx) + 0.5, vp.height);
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const [, sy] = vp.toScreen(0, y);
      ctx.moveTo(0, Math.round(sy) + 0.5);
      ctx.lineTo(vp.width, Math.round(sy) + 0.5);
    }
    ctx.stroke();
    // The world axes.
    ctx.strokeStyle = '#9aa5b1';
    ctx.beginPath();
    const [ox, oy] = vp.toScreen(0, 0);
    ctx.moveTo(Math.round(ox) + 0.5, 0);
    ctx.lineTo(Math.round(ox) + 0.5, vp.height);
    ctx.moveTo(0, Math.round(oy) + 0.5);
    ctx.lineTo(vp.width, Math.round(oy) + 0.5);
    ctx.stroke();
  }

  private drawTraces(m: RobotModel): void {
    this.traceLayers.draw(this.ctx, this.viewport, this.dpr, m, m.now - this.traceSeconds, this.traceSeconds);
  }

  private drawPreview(): void {
    const p = this.preview;
    if (!p) return;
    const ctx = this.ctx;
    ctx.save();
    ctx.globalAlpha = 0.35;
    ctx.lineWidth = 6;
    ctx.lineCap = 'round';
    ctx.lineJoin = 'round';
    p.forEach((pts, k) => {
      ctx.strokeStyle = k === 0 ? FRONT : FOLLOWER;
      ctx.beginPath();
      pts.forEach(([x, y], i) => {
        const [sx, sy] = this.viewport.toScreen(x, y);
        if (i === 0) ctx.moveTo(sx, sy);
        else ctx.lineTo(sx, sy);
      });
      ctx.stroke();
      const end = pts[pts.length - 1];
      if (end) {
        const [sx, sy] = this.viewport.toScreen(end[0], end[1]);
        ctx.beginPath();
        ctx.arc(sx, sy, 6, 0, Math.PI * 2);
        ctx.fillStyle = k === 0 ? FRONT : FOLLOWER;
        ctx.fill();
      }
    });
    ctx.restore();
  }

  private drawMarks(): void {
    const ctx = this.ctx;
    const vp = this.viewport;
    ctx.font = '700 13px system-ui, sans-serif';
    for (const mk of this.marks) {
      const [sx, sy] = vp.toScreen(mk.x, mk.y);
      if (sx < -50 || sy < -50 || sx > vp.width + 50 || sy > vp.height + 50) continue;
      ctx.strokeStyle = MARK;
      ctx.fillStyle = MARK;
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(sx, sy);
      ctx.lineTo(sx, sy - 26);
      ctx.stroke();
      ctx.beginPath();
      ctx.moveTo(sx, sy - 26);
      ctx.lineTo(sx + 14, sy - 21);
      ctx.lineTo(sx, sy - 16);
      ctx.fill();
      ctx.beginPath();
      ctx.arc(sx, sy, 3, 0, Math.PI * 2);
      ctx.fill();
      if (mk.note) {
        ctx.fillStyle = '#000';
        ctx.fillText(mk.note.slice(0, 40), sx + 17, sy - 18);
      }
    }
  }

  private poly(pts: Pt[]): void {
    const ctx = this.ctx;
    ctx.beginPath();
    pts.forEach(([x, y], i) => {
      const [sx, sy] = this.viewport.toScreen(x, y);
      if (i === 0) ctx.moveTo(sx, sy);
      else ctx.lineTo(sx, sy);
    });
    ctx.closePath();
  }

  private drawChain(m: RobotModel): void {
    const ctx = this.ctx;
    const vp = this.viewport;
    const g = this.geometry;
    const mods = m.state!.modules;
    const jr = Math.max(4, 0.018 * vp.pxPerM);
    // Links first (under the bodies): centre i -> joint i -> centre i+1.
    ctx.strokeStyle = '#222';
    ctx.lineWidth = Math.max(2, 0.012 * vp.pxPerM);
    for (let i = 0; i + 1 < mods.length; i++) {
      const a = mods[i];
      const b = mods[i + 1];
      const j = jointPosition(a.x, a.y, a.theta, g);
      ctx.beginPath();
      ctx.moveTo(...vp.toScreen(a.x, a.y));
      ctx.lineTo(...vp.toScreen(j[0], j[1]));
      ctx.lineTo(...vp.toScreen(b.x, b.y));
      ctx.stroke();
    }
    for (let i = mods.length - 1; i >= 0; i--) {
      const mod = mods[i];
      const shape = moduleShape(mod.x, mod.y, mod.theta, g);
      ctx.fillStyle = '#1b1b1b';
      for (const w of shape.wheels) {
        this.poly(w);
        ctx.fill();
      }
      this.poly(shape.body);
      ctx.fillStyle = i === 0 ? 'rgba(31, 91, 255, 0.55)' : 'rgba(214, 40, 40, 0.40)';
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = i === 0 ? '#0a2a8a' : '#6a0d0d';
      ctx.stroke();
      // Heading: a triangle from the centre to the nose.
      const [cx, cy] = vp.toScreen(mod.x, mod.y);
      const [nx, ny] = vp.toScreen(shape.nose[0], shape.nose[1]);
      const px = -(ny - cy) * 0.35;
      const py = (nx - cx) * 0.35;
      ctx.beginPath();
      ctx.moveTo(nx, ny);
      ctx.lineTo(cx + px, cy + py);
      ctx.lineTo(cx - px, cy - py);
      ctx.closePath();
      ctx.fillStyle = 'rgba(255,255,255,0.9)';
      ctx.fill();
      ctx.strokeStyle = '#111';
      ctx.lineWidth = 1;
      ctx.stroke();
    }
    for (let i = 0; i + 1 < mods.length; i++) {
      const a = mods[i];
      const [jx, jy] = vp.toScreen(...jointPosition(a.x, a.y, a.theta, g));
      ctx.beginPath();
      ctx.arc(jx, jy, jr, 0, Math.PI * 2);
      ctx.fillStyle = '#ffd60a';
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = '#000';
      ctx.stroke();
    }
  }

  private drawScaleBar(): void {
    const ctx = this.ctx;
    const vp = this.viewport;
    const len = niceStep(vp.pxPerM, 160);
    const px = len * vp.pxPerM;
    const x = 16;
    const y = vp.height - 22;
    ctx.fillStyle = 'rgba(255,255,255,0.85)';
    ctx.fillRect(x - 8, y - 26, px + 16, 40);
    ctx.fillStyle = '#000';
    ctx.fillRect(x, y, px, 6);
    ctx.fillRect(x, y - 6, 2, 12);
    ctx.fillRect(x + px - 2, y - 6, 2, 12);
    ctx.font = '700 14px system-ui, sans-serif';
    ctx.fillText(formatLength(len), x, y - 9);
    const grid = niceStep(vp.pxPerM, 110);
    ctx.font = '500 12px system-ui, sans-serif';
    ctx.fillText(`grid ${formatLength(grid)}`, x + px + 14, y + 6);
  }
}
