// The 3 s preview: while a control is held, ask the server (POST /api/robots/{id}/preview with
// the command asked) where every module of the chain will go under it, a few times a second,
// and keep the answer as one polyline per module for the path view to draw faintly. The server
// computes it with the simulator's control law and plant; a server without the endpoint (404)
// is asked no more, and the page works without it. `parsePreview` is pure and accepts the
// shapes a server may reasonably answer (see its comment).
import type { Pt } from './chain';

/** Refresh period while a control is held, ms. */
export const PREVIEW_PERIOD_MS = 250;

interface XY {
  x: number;
  y: number;
}

const isXY = (p: unknown): p is XY =>
  !!p && typeof p === 'object' && Number.isFinite((p as XY).x) && Number.isFinite((p as XY).y);

const toPts = (a: unknown): Pt[] | undefined =>
  Array.isArray(a) && a.length > 0 && a.every(isXY) ? a.map((p) => [p.x, p.y] as Pt) : undefined;

/** One polyline per module (module 0 first) from a preview answer, or undefined when the shape
 * is not understood. Accepted: `{"modules": [[{x, y, ...}, ...], ...]}` or `{"paths": ...}`
 * (per module, a list of points); `{"steps"|"states"|"poses": [{"modules": [{x, y}, ...]}, ...]}`
 * or a list of lists of module poses per step (transposed here); and a bare list of either. */
export function parsePreview(answer: unknown): Pt[][] | undefined {
  const root = answer as Record<string, unknown> | unknown[] | null;
  if (!root || typeof root !== 'object') return undefined;
  const candidates: unknown[] = Array.isArray(root)
    ? [root]
    : [root.modules, root.paths, root.steps, root.states, root.poses, root.trajectory];
  for (const c of candidates) {
    if (!Array.isArray(c) || c.length === 0) continue;
    // Per module: a list of point lists.
    const perModule = c.map(toPts);
    if (perModule.every((p) => p !== undefined)) return perModule as Pt[][];
    // Per step: {modules: [...]} or a bare list of module poses.
    const steps = c.map((s) => toPts(Array.isArray(s) ? s : (s as { modules?: unknown })?.modules));
    if (steps.every((p) => p !== undefined)) {
      const n = Math.min(...(steps as Pt[][]).map((s) => s.length));
      return Array.from({ length: n }, (_, k) => (steps as Pt[][]).map((s) => s[k]));
    }
  }
  return undefined;
}

export type PreviewFetch = (cmd: { v: number; omega: number }) => Promise<unknown>;

/** Asks for previews while driving, at most one request in flight, and remembers a 404. */
export class Previewer {
  paths: Pt[][] | undefined;
  unavailable = false;
  private inFlight = false;
  private lastAt = -Infinity;

  constructor(private readonly fetchPreview: PreviewFetch) {}

  /** Called on every drive tick with the command asked (null when nothing is held). */
  tick(cmd: { v: number; omega: number } | null, nowMs: number): void {
    if (!cmd || (cmd.v === 0 && cmd.omega === 0)) {
      this.paths = undefined;
      return;
    }
    if (this.unavailable || this.inFlight || nowMs - this.lastAt < PREVIEW_PERIOD_MS) return;
    this.inFlight = true;
    this.lastAt = nowMs;
    this.fetchPreview(cmd)
      .then((a) => {
        this.paths = parsePreview(a);
      })
      .catch((e: { status?: number }) => {
        if (e && (e.status === 404 || e.status === 405)) this.unavailable = true;
        this.paths = undefined;
      })
      .finally(() => {
        this.inFlight = false;
      });
  }

  clear(): void {
    this.paths = undefined;
  }
}
