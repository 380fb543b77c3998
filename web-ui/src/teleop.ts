// The teleop WebSocket of the robot being driven: sends DriveCommand frames (seq, sent_ns on
// the browser's clock, recorded for the latency tracker), the explicit `{"type":"arm"}`, and
// reads the server's lease, arm and error frames. Reconnects with back-off (src/socket.ts);
// a new connection starts disarmed as far as this page is concerned and never drives by itself.
import { Link, socketUrl, type LinkState } from './socket';
import type { LeaseView, TeleopServerFrame } from './types';

export interface TeleopHooks {
  lease(lease: LeaseView | null, you: boolean, change: string): void;
  /** The server's arm state; `undefined` until a server that has arm frames sends one. */
  arm(armed: boolean, why: string): void;
  error(message: string, seq: number | null): void;
  link(state: LinkState): void;
  opened(): void;
  /** See `LinkHooks.closed`. */
  closed(why: string, unopened: number): void;
  /** A frame with this seq went out now (ms, performance clock). */
  sent(seq: number, atMs: number): void;
}

/** The wall clock in ns since the Unix epoch, as a JSON-safe integer-valued number. */
export function nowNs(): number {
  return Math.round((performance.timeOrigin + performance.now()) * 1e6);
}

export class TeleopLink {
  private readonly link: Link;
  private seq = 0;
  /** Whether this server has said anything about arming (newer servers do on connect). */
  serverHasArm = false;
  serverArmed = false;
  armWhy = '';
  /** The last drive frame sent (for the page's tests and benchmark). */
  lastSent: { seq: number; v: number; omega: number; sent_ns: number } | undefined;
  framesSent = 0;

  constructor(
    readonly robot: string,
    token: string,
    private readonly hooks: TeleopHooks,
  ) {
    this.link = new Link(() => socketUrl(location, `/api/robots/${encodeURIComponent(robot)}/teleop`, token), {
      message: (d) => this.onMessage(d),
      opened: () => {
        this.serverHasArm = false;
        this.serverArmed = false;
        hooks.opened();
      },
      closed: (why, unopened) => hooks.closed(why, unopened),
      changed: (s) => hooks.link(s),
    });
  }

  get state(): LinkState {
    return this.link.state;
  }

  get open(): boolean {
    return this.link.open;
  }

  /** One drive frame; false when the socket is not open. */
  drive(v: number, omega: number): boolean {
    if (!this.link.open) return false;
    const seq = ++this.seq;
    const frame = { v, omega, seq, sent_ns: nowNs() };
    const ok = this.link.send(JSON.stringify(frame));
    if (ok) {
      this.lastSent = frame;
      this.framesSent++;
      this.hooks.sent(seq, performance.now());
    }
    return ok;
  }

  /** Asks the server to arm this socket (after an e-stop); the operator's explicit action. */
  arm(): boolean {
    return this.link.send(JSON.stringify({ type: 'arm' }));
  }

  retryNow(): void {
    this.link.retryNow();
  }

  stop(): void {
    this.link.stop();
  }

  private onMessage(data: string): void {
    let f: TeleopServerFrame;
    try {
      f = JSON.parse(data) as TeleopServerFrame;
    } catch {
      return;
    }
    if (f.type === 'lease') this.hooks.lease(f.lease ?? null, !!f.you, f.change ?? '');
    else if (f.type === 'arm') {
      this.serverHasArm = true;
      this.serverArmed = !!f.armed;
      this.armWhy = f.why ?? '';
      this.hooks.arm(!!f.armed, f.why ?? '');
    } else if (f.type === 'error') this.hooks.error(String(f.error ?? 'refused'), f.seq ?? null);
  }
}
