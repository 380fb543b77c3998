// Reconnect timing for the two WebSockets: exponential back-off with jitter, capped, reset
// once a connection has stayed up for a while. Pure: the caller passes the clock and random.

export interface BackoffOptions {
  initialMs: number;
  maxMs: number;
  factor: number;
  /** Fraction of the delay added at random (0..1). */
  jitter: number;
  /** A connection open this long counts as healthy: the next failure starts over. */
  healthyAfterMs: number;
}

export const DEFAULT_BACKOFF: BackoffOptions = {
  initialMs: 500,
  maxMs: 8000,
  factor: 2,
  jitter: 0.2,
  healthyAfterMs: 5000,
};

export class Backoff {
  private attempt = 0;
  private openedAt: number | undefined;
  constructor(
    private readonly opts: BackoffOptions = DEFAULT_BACKOFF,
    private readonly random: () => number = Math.random,
  ) {}

  /** How many failures in a row so far. */
  get attempts(): number {
    return this.attempt;
  }

  opened(nowMs: number): void {
    this.openedAt = nowMs;
  }

  /** The socket closed or failed at `nowMs`: the delay before the next try, ms. */
  failed(nowMs: number): number {
    if (this.openedAt !== undefined && nowMs - this.openedAt >= this.opts.healthyAfterMs) this.attempt = 0;
    this.openedAt = undefined;
    const base = Math.min(this.opts.maxMs, this.opts.initialMs * this.opts.factor ** this.attempt);
    this.attempt++;
    return Math.round(Math.min(this.opts.maxMs, base * (1 + this.opts.jitter * this.random())));
  }

  reset(): void {
    this.attempt = 0;
    this.openedAt = undefined;
  }
}
