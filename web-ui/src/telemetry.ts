// The telemetry WebSocket of one robot: every RobotState frame parsed and handed on with its
// arrival time (performance clock), the state rate, and the link state. Reconnects with
// back-off (src/socket.ts).
import { Link, socketUrl, type LinkState } from './socket';
import { RateMeter } from './stats';
import type { RobotState } from './types';

export interface TelemetryHooks {
  state(s: RobotState, atMs: number): void;
  link(state: LinkState): void;
  closed(why: string): void;
}

export class TelemetryLink {
  private readonly link: Link;
  readonly rate = new RateMeter(2000);
  lastAt = -Infinity;

  constructor(
    readonly robot: string,
    token: string,
    private readonly hooks: TelemetryHooks,
  ) {
    this.link = new Link(() => socketUrl(location, `/api/robots/${encodeURIComponent(robot)}/telemetry`, token), {
      message: (d) => this.onMessage(d),
      opened: () => {},
      closed: (why) => hooks.closed(why),
      changed: (s) => hooks.link(s),
    });
  }

  get state(): LinkState {
    return this.link.state;
  }

  /** Milliseconds since the last state (Infinity before the first). */
  silenceMs(nowMs: number): number {
    return nowMs - this.lastAt;
  }

  retryNow(): void {
    this.link.retryNow();
  }

  stop(): void {
    this.link.stop();
  }

  private onMessage(data: string): void {
    let s: RobotState;
    try {
      s = JSON.parse(data) as RobotState;
    } catch {
      return;
    }
    if (!s || !Array.isArray(s.modules)) return;
    const now = performance.now();
    this.lastAt = now;
    this.rate.tick(now);
    this.hooks.state(s, now);
  }
}
