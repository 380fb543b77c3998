// Command latency on the browser's own clock: the time from sending teleop frame `seq` to the
// first telemetry state whose `last_cmd.seq` echoes it (round trip), p50/p95 over the last 10 s;
// and the agent's own `applied_ns - received_ns`. Pure: the caller passes times in ms.
import { WindowedSamples } from './stats';
import type { RobotState } from './types';

export const LATENCY_WINDOW_MS = 10_000;
/** Frames waiting for their echo; older ones are forgotten (they were overtaken). */
const MAX_PENDING = 256;

export interface LatencySummary {
  n: number;
  p50: number;
  p95: number;
}

export class LatencyTracker {
  private readonly pending = new Map<number, number>();
  readonly roundTrip = new WindowedSamples(LATENCY_WINDOW_MS);
  readonly agentApply = new WindowedSamples(LATENCY_WINDOW_MS);
  private lastAppliedKey = '';

  /** A frame with this seq went out at `nowMs`. */
  sent(seq: number, nowMs: number): void {
    this.pending.set(seq, nowMs);
    if (this.pending.size > MAX_PENDING) {
      const oldest = this.pending.keys().next().value;
      if (oldest !== undefined) this.pending.delete(oldest);
    }
  }

  /** A state arrived at `nowMs`; returns the round trip it completed, if any (ms). */
  state(state: Pick<RobotState, 'last_cmd'>, nowMs: number): number | undefined {
    const lc = state.last_cmd;
    if (!lc) return undefined;
    const key = `${lc.seq ?? ''}/${lc.received_ns}`;
    if (key !== this.lastAppliedKey) {
      this.lastAppliedKey = key;
      const apply = (lc.applied_ns - lc.received_ns) / 1e6;
      if (Number.isFinite(apply) && apply >= 0) this.agentApply.add(nowMs, apply);
    }
    const seq = lc.seq;
    // Only a teleop frame's echo is this page's: an API client's command numbers its own.
    if (seq === undefined || seq === null || lc.source !== 'teleop') return undefined;
    const t = this.pending.get(seq);
    // Frames up to this seq will never echo now (the robot has moved on): forget them.
    for (const s of this.pending.keys()) if (s <= seq) this.pending.delete(s);
    if (t === undefined) return undefined;
    const rtt = nowMs - t;
    this.roundTrip.add(nowMs, rtt);
    return rtt;
  }

  get pendingCount(): number {
    return this.pending.size;
  }

  summary(nowMs: number): { rtt: LatencySummary; apply: LatencySummary } {
    return { rtt: this.roundTrip.summary(nowMs), apply: this.agentApply.summary(nowMs) };
  }

  reset(): void {
    this.pending.clear();
    this.roundTrip.clear();
    this.agentApply.clear();
    this.lastAppliedKey = '';
  }
}
