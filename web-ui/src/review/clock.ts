// The review page's playback clock, pure: a position in session seconds that advances at
// `speed` times wall-clock time while playing, stops at the end, and can be sought, with the
// wall clock passed in (so tests drive it).

export const SPEEDS = [1, 2, 4, 8, 16, 32, 64] as const;

export class PlaybackClock {
  private pos = 0;
  private anchorMs: number | undefined;
  private anchorPos = 0;
  speed = 1;

  constructor(
    /** Session length, s. */
    public end: number,
    /** The start, s. */
    public start = 0,
  ) {
    this.pos = start;
  }

  get playing(): boolean {
    return this.anchorMs !== undefined;
  }

  /** The position at wall time nowMs (advancing it while playing; at the end it stops). */
  at(nowMs: number): number {
    if (this.anchorMs === undefined) return this.pos;
    const p = this.anchorPos + ((nowMs - this.anchorMs) / 1000) * this.speed;
    if (p >= this.end) {
      this.pos = this.end;
      this.anchorMs = undefined;
    } else {
      this.pos = Math.max(this.start, p);
    }
    return this.pos;
  }

  /** Plays from the current position (from the start again when at the end). */
  play(nowMs: number): void {
    if (this.playing) return;
    if (this.pos >= this.end) this.pos = this.start;
    this.anchorMs = nowMs;
    this.anchorPos = this.pos;
  }

  pause(nowMs: number): void {
    this.at(nowMs);
    this.anchorMs = undefined;
  }

  toggle(nowMs: number): void {
    if (this.playing) this.pause(nowMs);
    else this.play(nowMs);
  }

  /** Moves to position s (clamped), carrying on playing from there if it was. */
  seek(s: number, nowMs: number): void {
    this.pos = Math.max(this.start, Math.min(this.end, s));
    if (this.anchorMs !== undefined) {
      this.anchorMs = nowMs;
      this.anchorPos = this.pos;
    }
  }

  /** Changes the speed without a jump in position. */
  setSpeed(speed: number, nowMs: number): void {
    const p = this.at(nowMs);
    this.speed = speed > 0 && Number.isFinite(speed) ? speed : 1;
    if (this.anchorMs !== undefined) {
      this.anchorMs = nowMs;
      this.anchorPos = p;
    }
  }

  /** A new length (a session still recording, reloaded); the position is kept within it. */
  setEnd(end: number, nowMs: number): void {
    const p = this.at(nowMs);
    this.end = Math.max(this.start, end);
    this.seek(Math.min(p, this.end), nowMs);
  }
}
