// The replayed robot: a RobotModel (what the live path view draws) filled from a session track
// instead of telemetry. At a cursor time it holds the chain's pose there (interpolated between
// real samples) as its state, and each module's trace up to that time. Moving forward appends
// the rows passed; moving back, or a new track (a detail window spliced in), starts the traces
// over. Pure (no DOM).
import { Ring } from '../ring';
import { RobotModel } from '../robot';
import type { JointState, ModuleState, Mode, RobotState, Track } from '../types';
import { DEFAULT_MAX_POINTS, indexAtOrBefore, MAX_POINTS_CEILING, posesAt, rowCount, wheelRight } from './columns';

/** Trace rows per module: an overview (up to twice its 2000 rows while a recording grows) plus
 * the two largest detail windows (20,000 each: the zoom's and the cursor's). */
export const REPLAY_TRACE_CAPACITY = 2 * DEFAULT_MAX_POINTS + 2 * MAX_POINTS_CEILING;

const num = (v: number | null | undefined): number => (typeof v === 'number' && Number.isFinite(v) ? v : 0);

export class ReplayModel extends RobotModel {
  private track: Track | undefined;
  /** The last row pushed into the traces (-1: none). */
  private filled = -1;
  private cursorS = 0;
  /** The row at or before the cursor (-1 before the first). */
  row = -1;

  constructor(id: string) {
    super(id, REPLAY_TRACE_CAPACITY, 1);
  }

  /** Session seconds at the cursor (the path view draws traces up to it). */
  override get now(): number {
    return this.cursorS;
  }

  private restart(modules: number): void {
    if (this.traces.length !== modules) this.traces = Array.from({ length: modules }, () => new Ring(REPLAY_TRACE_CAPACITY, 3));
    this.clearTraces();
    this.filled = -1;
  }

  /** Shows the chain at time tNs (ns since the epoch, on the track's axis). */
  show(track: Track, tNs: number): void {
    const n = rowCount(track);
    const modules = track.x.length;
    if (track !== this.track || this.traces.length !== modules) {
      this.track = track;
      this.restart(modules);
    }
    const idx = indexAtOrBefore(track.t_ns, tNs);
    if (idx < this.filled) this.restart(modules);
    const t0 = track.start_ns;
    // Rows beyond the ring's capacity (not expected) keep the newest.
    for (let i = Math.max(this.filled + 1, idx - REPLAY_TRACE_CAPACITY + 1); i <= idx; i++) {
      const ts = (track.t_ns[i] - t0) / 1e9;
      for (let m = 0; m < modules; m++) this.traces[m].push(ts, track.x[m][i], track.y[m][i]);
    }
    this.filled = Math.max(this.filled, idx);
    this.row = idx;
    this.cursorS = (tNs - t0) / 1e9;
    this.state = n === 0 ? undefined : stateAt(track, Math.max(0, idx), tNs);
    this.version++;
  }
}

/** A RobotState for the path view: poses at tNs, everything else from row `i`. */
export function stateAt(track: Track, i: number, tNs: number): RobotState {
  const poses = posesAt(track, tNs);
  const modules: ModuleState[] = poses.map((p, m) => ({
    x: p.x,
    y: p.y,
    theta: p.theta,
    v: 0,
    omega: 0,
    wheel: { right: num(wheelRight(track)[m]?.[i]), left: num(track.wheel_left?.[m]?.[i]) },
    wheel_cmd: { right: num(track.wheel_cmd_right?.[m]?.[i]), left: num(track.wheel_cmd_left?.[m]?.[i]) },
  }));
  const joints: JointState[] = (track.joint_angle ?? []).map((col, j) => ({
    angle: num(col[i]),
    desired: num(track.joint_desired?.[j]?.[i]),
    error: num(track.joint_error?.[j]?.[i]),
  }));
  return {
    robot: track.robot,
    seq: i,
    stamp_ns: tNs,
    mode: (track.mode?.[i] ?? 'idle') as Mode,
    modules,
    joints,
    cmd: { v: num(track.cmd_v?.[i]), omega: num(track.cmd_omega?.[i]) },
  };
}

/** The box around every module's positions in a track, m (undefined when empty). */
export function trackBox(track: Track): { x0: number; y0: number; x1: number; y1: number } | undefined {
  let x0 = Infinity;
  let y0 = Infinity;
  let x1 = -Infinity;
  let y1 = -Infinity;
  for (let m = 0; m < track.x.length; m++)
    for (let i = 0; i < track.x[m].length; i++) {
      const x = track.x[m][i];
      const y = track.y[m][i];
      if (!Number.isFinite(x) || !Number.isFinite(y)) continue;
      if (x < x0) x0 = x;
      if (x > x1) x1 = x;
      if (y < y0) y0 = y;
      if (y > y1) y1 = y;
    }
  return Number.isFinite(x0) ? { x0, y0, x1, y1 } : undefined;
}
