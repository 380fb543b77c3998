// The 3 s preview: while a control is held, ask the server (POST /api/robots/{id}/preview with
// the command asked) where every module of the chain will go under it, a few times a second,
// and keep the answer as one polyline per module for the path view to draw faintly. The server
// computes it with the simulator's control law and plant; a server without the endpoint (404)
// is asked no more, and the page works without it. `parsePreview` is pure.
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

/** One polyline per module (module 0 first) from the server's answer,
 * `{"modules": [[{"x", "y"}, ...], ...]}` (the start, then a point every `sample_s`), or
 * undefined when it is not that. */
export function parsePreview(answer: unknown): Pt[][] | undefined {
  const modules = (answer as { modules?: unknown } | null)?.modules;
  if (!Array.isArray(modules) || modules.length === 0) return undefined;
  const paths = modules.map(toPts);
  return paths.every((p) => p !== undefined) ? (paths as Pt[][]) : undefined;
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
      .catch((e: { status?: number; message?: string }) => {
        // A server without the endpoint; not a robot that has not reported yet (also a 404).
        const noEndpoint = e?.status === 405 || (e?.status === 404 && /no endpoint/.test(e.message ?? ''));
        if (noEndpoint) this.unavailable = true;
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
