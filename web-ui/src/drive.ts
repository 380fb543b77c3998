// The drive loop's rules, pure (clock and sender injected, so vitest runs them):
// - FrameScheduler: while a control is held, frames go out at a steady rate (every periodMs,
//   sooner on a change but never closer than minGapMs); the first press sends at once; letting
//   go sends one zero frame at once; nothing is sent while idle.
// - DriveController: what may drive. Blockers (e-stop seen, disarmed, telemetry stale, socket
//   down, no operator role) hold the command at zero; a blocker coming on, and every "stop and
//   forget" event (blur, hidden page, gamepad gone, socket closed), sends the zero frame if
//   driving and drops all held input, so nothing resumes until the operator presses again.

export interface Cmd {
  v: number;
  omega: number;
}

export const ZERO: Cmd = Object.freeze({ v: 0, omega: 0 });

export const isZero = (c: Cmd | null | undefined): boolean => !c || (c.v === 0 && c.omega === 0);

export class FrameScheduler {
  private active = false;
  private lastAt = -Infinity;
  private last: Cmd = ZERO;

  constructor(
    readonly periodMs = 33,
    readonly minGapMs = 20,
  ) {}

  get driving(): boolean {
    return this.active;
  }

  /** The frame to send now for the command held (`null`/zero: none held), if any. */
  step(cmd: Cmd | null, nowMs: number): Cmd | undefined {
    if (isZero(cmd)) {
      if (!this.active) return undefined;
      return this.emit(ZERO, nowMs, false);
    }
    const c = cmd as Cmd;
    if (!this.active) return this.emit(c, nowMs, true);
    const since = nowMs - this.lastAt;
    const changed = c.v !== this.last.v || c.omega !== this.last.omega;
    if (since >= this.periodMs || (changed && since >= this.minGapMs)) return this.emit(c, nowMs, true);
    return undefined;
  }

  /** Stops at once: the zero frame to send if driving. */
  stop(nowMs: number): Cmd | undefined {
    return this.active ? this.emit(ZERO, nowMs, false) : undefined;
  }

  private emit(c: Cmd, nowMs: number, active: boolean): Cmd {
    this.active = active;
    this.lastAt = nowMs;
    this.last = { v: c.v, omega: c.omega };
    return this.last;
  }
}

export interface DriveHooks {
  /** Sends one drive frame; false when it could not go out. */
  send(cmd: Cmd): boolean;
  /** Drops every held input (keys, joystick pointer, gamepad deadman). */
  forgetInputs(): void;
  now(): number;
}

export class DriveController {
  readonly scheduler: FrameScheduler;
  private readonly blockers = new Map<string, string>();
  /** Why driving last stopped by itself; cleared when the operator presses again. */
  stoppedWhy: string | null = null;
  /** The command last asked for (before blocking), for the page. */
  asked: Cmd = ZERO;
  sentFrames = 0;

  constructor(
    private readonly hooks: DriveHooks,
    scheduler = new FrameScheduler(),
  ) {
    this.scheduler = scheduler;
  }

  get blocked(): boolean {
    return this.blockers.size > 0;
  }

  /** The reasons driving is held at zero now, in words. */
  blockReasons(): string[] {
    return [...this.blockers.values()];
  }

  isBlockedBy(name: string): boolean {
    return this.blockers.has(name);
  }

  /** Input changed or the tick came: `asked` is what the held inputs ask for. */
  update(asked: Cmd | null): void {
    const held = !isZero(asked);
    this.asked = held ? (asked as Cmd) : ZERO;
    if (held && this.stoppedWhy !== null && !this.scheduler.driving) this.stoppedWhy = null;
    const out = this.scheduler.step(this.blocked ? null : asked, this.hooks.now());
    if (out) this.transmit(out);
  }

  /** Stops now and forgets every held input; `why` is shown until the next press. */
  stopAndForget(why: string): void {
    const wasActive = this.scheduler.driving || !isZero(this.asked);
    const out = this.scheduler.stop(this.hooks.now());
    if (out) this.transmit(out);
    this.hooks.forgetInputs();
    this.asked = ZERO;
    // Say why only when something was held: a stop while idle is no news.
    if (wasActive) this.stoppedWhy = why;
  }

  /** Sets or clears a blocker; one coming on stops and forgets held input. */
  setBlocker(name: string, on: boolean, why = name): void {
    if (on) {
      const was = this.blockers.has(name);
      this.blockers.set(name, why);
      if (!was) this.stopAndForget(why);
    } else {
      this.blockers.delete(name);
    }
  }

  private transmit(c: Cmd): void {
    if (this.hooks.send(c)) this.sentFrames++;
  }
}
