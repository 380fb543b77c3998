// The fleet list: every robot with its online state, mode (NO TELEMETRY once its states stop
// coming), lease holder, speed and the age of its last state, a marker when the server says
// something is wrong with it (its `problem`, e.g. two agents claiming its id; the text is its
// tooltip), and a small live path thumbnail (the front module's trace, fitted); a click picks
// the robot to watch and drive. Items are kept and updated in place.
import type { RobotModel } from '../robot';
import { MODE_WORDS, STALE_MS } from './status';
import { setClass, setText } from './dom';

interface Item {
  li: HTMLLIElement;
  button: HTMLButtonElement;
  canvas: HTMLCanvasElement;
  meta: HTMLElement;
  mode: HTMLElement;
  problem: HTMLElement;
  drawnVersion: number;
  drawnAt: number;
}

export class FleetList {
  private readonly items = new Map<string, Item>();

  constructor(
    private readonly root: HTMLElement,
    private readonly pick: (id: string) => void,
  ) {}

  render(models: RobotModel[], selected: string | undefined, nowMs: number): void {
    const seen = new Set<string>();
    for (const m of models) {
      seen.add(m.id);
      let it = this.items.get(m.id);
      if (!it) it = this.create(m.id);
      it.button.classList.toggle('selected', m.id === selected);
      it.button.setAttribute('aria-pressed', String(m.id === selected));
      const online = m.summary?.online ?? !!m.state;
      const mode = !online ? 'offline' : (m.state?.mode ?? m.summary?.mode ?? null);
      const latched = m.summary?.estop?.latched || mode === 'estop';
      // A state that stopped coming says nothing about the robot now: as the status bar does,
      // the pill says so rather than show the mode it last had.
      const stale = online && !latched && !(nowMs - m.stateAtMs <= STALE_MS);
      setText(it.mode, latched ? 'E-STOPPED' : stale ? MODE_WORDS.stale : mode ? MODE_WORDS[mode] : '—');
      setClass(it.mode, `pill ${latched ? 'mode-estop' : stale ? 'mode-stale' : mode ? `mode-${mode}` : ''}`);
      const problem = m.summary?.problem;
      const publishers = m.summary?.publishers ?? 0;
      setText(it.problem, problem ? (publishers > 1 ? `⚠ ${publishers} agents` : '⚠ problem') : '');
      setClass(it.problem, problem ? 'pill fleet-problem' : 'pill fleet-problem hidden');
      if (it.problem.title !== (problem ?? '')) it.problem.title = problem ?? '';
      const age = Number.isFinite(m.stateAtMs) ? (nowMs - m.stateAtMs) / 1000 : NaN;
      // The last speed only while the states come: a stale one is no reading.
      const v = stale || !online ? undefined : m.state?.modules[0]?.v;
      const lease = m.summary?.lease;
      const meta = [
        lease ? `lease: ${lease.holder} (${lease.source})` : 'lease: free',
        `speed ${v === undefined ? '—' : (Math.abs(v) < 5e-4 ? 0 : v * 100).toFixed(1) + ' cm/s'}`,
        `last state ${Number.isFinite(age) ? (age < 1 && !stale ? '<1 s' : age.toFixed(age < 10 ? 1 : 0) + ' s') + ' ago' : 'never'}`,
      ].join('\n');
      setText(it.meta, meta);
      if (m.version !== it.drawnVersion && nowMs - it.drawnAt > 500) {
        it.drawnVersion = m.version;
        it.drawnAt = nowMs;
        this.thumbnail(it.canvas, m);
      }
    }
    for (const [id, it] of this.items)
      if (!seen.has(id)) {
        it.li.remove();
        this.items.delete(id);
      }
  }

  private create(id: string): Item {
    const li = document.createElement('li');
    const button = document.createElement('button');
    button.type = 'button';
    button.className = 'fleet-item';
    button.dataset.robot = id;
    const canvas = document.createElement('canvas');
    canvas.width = 144;
    canvas.height = 144;
    const text = document.createElement('div');
    const name = document.createElement('div');
    name.className = 'fid';
    name.textContent = id;
    const mode = document.createElement('span');
    mode.className = 'pill';
    const problem = document.createElement('span');
    problem.className = 'pill fleet-problem hidden';
    const meta = document.createElement('div');
    meta.className = 'fmeta';
    meta.style.whiteSpace = 'pre-line';
    text.append(name, mode, problem, meta);
    button.append(canvas, text);
    button.addEventListener('click', () => this.pick(id));
    li.append(button);
    this.root.append(li);
    const it: Item = { li, button, canvas, meta, mode, problem, drawnVersion: -1, drawnAt: -Infinity };
    this.items.set(id, it);
    return it;
  }

  private thumbnail(c: HTMLCanvasElement, m: RobotModel): void {
    const ctx = c.getContext('2d');
    if (!ctx) return;
    const W = c.width;
    const H = c.height;
    ctx.fillStyle = '#f4f6f8';
    ctx.fillRect(0, 0, W, H);
    const r = m.traces[0];
    const s = m.state?.modules;
    if (!r || r.length === 0 || !s) return;
    const from = r.lowerBound(m.now - 600, 0);
    let x0 = Infinity,
      y0 = Infinity,
      x1 = -Infinity,
      y1 = -Infinity;
    for (let i = from; i < r.length; i++) {
      const x = r.get(i, 1);
      const y = r.get(i, 2);
      x0 = Math.min(x0, x);
      x1 = Math.max(x1, x);
      y0 = Math.min(y0, y);
      y1 = Math.max(y1, y);
    }
    for (const p of s) {
      x0 = Math.min(x0, p.x);
      x1 = Math.max(x1, p.x);
      y0 = Math.min(y0, p.y);
      y1 = Math.max(y1, p.y);
    }
    const span = Math.max(x1 - x0, y1 - y0, 0.5);
    const k = (W * 0.84) / span;
    const cx = (x0 + x1) / 2;
    const cy = (y0 + y1) / 2;
    const sx = (x: number) => W / 2 + (x - cx) * k;
    const sy = (y: number) => H / 2 - (y - cy) * k;
    ctx.strokeStyle = '#1f5bff';
    ctx.lineWidth = 3;
    ctx.beginPath();
    const step = Math.max(1, Math.floor((r.length - from) / 400));
    for (let i = from; i < r.length; i += step) {
      if (i === from) ctx.moveTo(sx(r.get(i, 1)), sy(r.get(i, 2)));
      else ctx.lineTo(sx(r.get(i, 1)), sy(r.get(i, 2)));
    }
    ctx.stroke();
    ctx.fillStyle = '#d62828';
    for (let i = s.length - 1; i >= 0; i--) {
      ctx.beginPath();
      ctx.arc(sx(s[i].x), sy(s[i].y), i === 0 ? 7 : 5, 0, Math.PI * 2);
      ctx.fillStyle = i === 0 ? '#1f5bff' : '#d62828';
      ctx.fill();
    }
  }
}
