// The path view's camera, pure: world metres (x right, y up) to CSS pixels (y down) and back,
// zoom about a point (wheel, pinch), pan by a pixel drag, follow a point, and "nice" 1-2-5
// steps for the metric grid and the scale bar.

export const MIN_PX_PER_M = 5;
export const MAX_PX_PER_M = 20000;

export class Viewport {
  /** World point at the canvas centre. */
  cx = 0;
  cy = 0;
  pxPerM = 400;
  width = 1;
  height = 1;

  resize(width: number, height: number): void {
    this.width = Math.max(1, width);
    this.height = Math.max(1, height);
  }

  toScreen(x: number, y: number): [number, number] {
    return [this.width / 2 + (x - this.cx) * this.pxPerM, this.height / 2 - (y - this.cy) * this.pxPerM];
  }

  toWorld(px: number, py: number): [number, number] {
    return [this.cx + (px - this.width / 2) / this.pxPerM, this.cy - (py - this.height / 2) / this.pxPerM];
  }

  /** Zooms by `factor` keeping the world point under (px, py) where it is. */
  zoomAt(px: number, py: number, factor: number): void {
    const [wx, wy] = this.toWorld(px, py);
    this.pxPerM = Math.max(MIN_PX_PER_M, Math.min(MAX_PX_PER_M, this.pxPerM * factor));
    const [nx, ny] = this.toWorld(px, py);
    this.cx += wx - nx;
    this.cy += wy - ny;
  }

  /** Moves the view with a drag of (dx, dy) px: the world follows the pointer. */
  pan(dx: number, dy: number): void {
    this.cx -= dx / this.pxPerM;
    this.cy += dy / this.pxPerM;
  }

  centreOn(x: number, y: number): void {
    this.cx = x;
    this.cy = y;
  }

  /** Fits the box [x0, x1] x [y0, y1] with a margin (fraction of the view). */
  fit(x0: number, y0: number, x1: number, y1: number, margin = 0.1): void {
    const w = Math.max(x1 - x0, 0.2);
    const h = Math.max(y1 - y0, 0.2);
    const s = Math.min(this.width / w, this.height / h) * (1 - 2 * margin);
    this.pxPerM = Math.max(MIN_PX_PER_M, Math.min(MAX_PX_PER_M, s));
    this.centreOn((x0 + x1) / 2, (y0 + y1) / 2);
  }

  /** The world box visible now. */
  visible(): { x0: number; y0: number; x1: number; y1: number } {
    const [x0, y1] = this.toWorld(0, 0);
    const [x1, y0] = this.toWorld(this.width, this.height);
    return { x0, y0, x1, y1 };
  }
}

/** The largest 1-2-5 step (m) whose length on screen is at most `maxPx`. */
export function niceStep(pxPerM: number, maxPx: number): number {
  const raw = maxPx / pxPerM;
  const exp = Math.floor(Math.log10(raw));
  const base = 10 ** exp;
  for (const m of [5, 2, 1]) if (m * base <= raw) return m * base;
  return base;
}

/** A distance in words: "50 cm", "2 m", "5 mm". */
export function formatLength(m: number): string {
  if (m >= 1) return `${+m.toPrecision(3)} m`;
  if (m >= 0.01) return `${+(m * 100).toPrecision(3)} cm`;
  return `${+(m * 1000).toPrecision(3)} mm`;
}
