// Windowed statistics (percentiles over the samples of the last N ms) and a rate meter. Pure:
// times are passed in (ms on any monotonic clock), so tests control the clock.
import { Ring } from './ring';

/** The p-th percentile (0..100) of `values`, nearest-rank on a sorted copy; NaN when empty. */
export function percentile(values: ArrayLike<number>, p: number): number {
  const n = values.length;
  if (n === 0) return NaN;
  const sorted = Array.from(values).sort((a, b) => a - b);
  const rank = Math.ceil((Math.min(100, Math.max(0, p)) / 100) * n);
  return sorted[Math.min(n - 1, Math.max(0, rank - 1))];
}

/** Samples of the last `windowMs`; bounded by `capacity` (oldest dropped first). */
export class WindowedSamples {
  private readonly ring: Ring;
  constructor(
    readonly windowMs: number,
    capacity = 4096,
  ) {
    this.ring = new Ring(capacity, 2);
  }

  add(nowMs: number, value: number): void {
    if (!Number.isFinite(value)) return;
    this.ring.push(nowMs, value);
  }

  /** Forgets the samples older than the window. */
  prune(nowMs: number): void {
    this.ring.dropOldest(this.ring.lowerBound(nowMs - this.windowMs, 0));
  }

  values(nowMs: number): number[] {
    this.prune(nowMs);
    const out: number[] = [];
    for (let i = 0; i < this.ring.length; i++) out.push(this.ring.get(i, 1));
    return out;
  }

  summary(nowMs: number): { n: number; p50: number; p95: number; max: number } {
    const v = this.values(nowMs);
    return {
      n: v.length,
      p50: percentile(v, 50),
      p95: percentile(v, 95),
      max: v.length ? Math.max(...v) : NaN,
    };
  }

  clear(): void {
    this.ring.clear();
  }
}

/** Events per second over the last `windowMs` (the state rate). */
export class RateMeter {
  private readonly times: Ring;
  constructor(
    readonly windowMs = 2000,
    capacity = 2048,
  ) {
    this.times = new Ring(capacity, 1);
  }

  tick(nowMs: number): void {
    this.times.push(nowMs);
  }

  rate(nowMs: number): number {
    this.times.dropOldest(this.times.lowerBound(nowMs - this.windowMs, 0));
    const n = this.times.length;
    if (n < 2) return 0;
    // From the oldest event in the window to now: a stream that stops decays to 0.
    const span = nowMs - this.times.get(0);
    return span > 0 ? ((n - 1) / span) * 1000 : 0;
  }

  clear(): void {
    this.times.clear();
  }
}
