// What the page keeps of one robot, pure (no DOM): its newest state, its RobotInfo, each
// module's trace (t, x, y in a bounded ring, a point kept per 2 mm of travel or per second) and
// each joint's history for the plots (t, angle, desired, error, p, i, d, output over the last
// 30 s). Memory is fixed at construction, whatever the session length.
import { Ring } from './ring';
import type { RobotInfo, RobotState, RobotSummary } from './types';

/** Longest trace kept, seconds (the view picks how much of it to draw). */
export const TRACE_MAX_S = 1800;
/** Trace points per module: 30 min at 50 Hz, whatever the decimation does. */
export const TRACE_CAPACITY = 90_000;
/** A new trace point once the module moved this far, m... */
export const TRACE_MIN_STEP_M = 0.002;
/** ...or this long passed, s (so time-based trimming stays accurate when still). */
export const TRACE_MAX_GAP_S = 1;
/** The joint plots' span, s. */
export const HISTORY_S = 30;
/** Joint history records: 30 s at up to 200 Hz. */
export const HISTORY_CAPACITY = 6000;
export const JOINT_FIELDS = 8; // t, angle, desired, error, p, i, d, output

export class RobotModel {
  state: RobotState | undefined;
  stateAtMs = -Infinity;
  info: RobotInfo | undefined;
  summary: RobotSummary | undefined;
  traces: Ring[] = [];
  joints: Ring[] = [];
  /** Time origin of the page's plots and traces (s of the robot's stamp). */
  private t0: number | undefined;
  /** Counts states taken, and traces cleared (the views redraw on change). */
  version = 0;
  /** Counts trace clears (cached drawings of the traces start over). */
  clears = 0;

  constructor(
    readonly id: string,
    private readonly traceCapacity = TRACE_CAPACITY,
    private readonly historyCapacity = HISTORY_CAPACITY,
  ) {}

  /** Seconds on the robot's clock since the first state seen. */
  time(s: RobotState): number {
    const t = s.stamp_ns / 1e9;
    if (this.t0 === undefined) this.t0 = t;
    return t - this.t0;
  }

  ingest(s: RobotState, atMs: number): void {
    const t = this.time(s);
    this.state = s;
    this.stateAtMs = atMs;
    this.version++;
    s.modules.forEach((m, i) => {
      let ring = this.traces[i];
      if (!ring) ring = this.traces[i] = new Ring(this.traceCapacity, 3);
      const n = ring.length;
      if (n === 0) {
        ring.push(t, m.x, m.y);
        return;
      }
      const lx = ring.get(n - 1, 1);
      const ly = ring.get(n - 1, 2);
      const lt = ring.get(n - 1, 0);
      if (Math.hypot(m.x - lx, m.y - ly) >= TRACE_MIN_STEP_M || t - lt >= TRACE_MAX_GAP_S || t < lt) ring.push(t, m.x, m.y);
    });
    s.joints.forEach((j, i) => {
      let ring = this.joints[i];
      if (!ring) ring = this.joints[i] = new Ring(this.historyCapacity, JOINT_FIELDS);
      const tm = j.terms;
      ring.push(t, j.angle, j.desired, j.error, tm?.p ?? NaN, tm?.i ?? NaN, tm?.d ?? NaN, tm?.output ?? NaN);
      // Keep 30 s, plus a little so the left edge of the plot is full.
      const cut = ring.lowerBound(t - HISTORY_S - 1, 0);
      if (cut > 0) ring.dropOldest(cut);
    });
  }

  /** The newest time seen (s since the first state), or 0. */
  get now(): number {
    return this.state ? this.time(this.state) : 0;
  }

  clearTraces(): void {
    for (const r of this.traces) r.clear();
    this.version++;
    this.clears++;
  }

  get moduleCount(): number {
    return this.state?.modules.length ?? this.info?.modules ?? 0;
  }
}
