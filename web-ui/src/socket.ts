// A WebSocket that reconnects by itself with back-off (src/backoff.ts) and says what it is
// doing (connecting, open, waiting to retry, closed for good), for the status bar. It never
// replays anything on reconnect: the owner decides what a new connection means.
import { Backoff } from './backoff';

export type LinkState =
  | { kind: 'connecting'; attempt: number }
  | { kind: 'open'; since: number }
  | { kind: 'waiting'; retryAt: number; attempt: number; why: string }
  | { kind: 'stopped' };

export interface LinkHooks {
  message(data: string): void;
  opened(): void;
  /** The socket closed or failed (not when stop() was called); `unopened` counts the tries in
   * a row that failed before the socket opened (a refused handshake: the browser never says
   * why, with what status). */
  closed(why: string, unopened: number): void;
  changed(state: LinkState): void;
}

/** ws(s)://host/path with the token as the query (browsers cannot set headers on sockets). */
export function socketUrl(loc: Pick<Location, 'protocol' | 'host'>, path: string, token: string): string {
  const scheme = loc.protocol === 'https:' ? 'wss:' : 'ws:';
  return `${scheme}//${loc.host}${path}?token=${encodeURIComponent(token)}`;
}

export class Link {
  private ws: WebSocket | undefined;
  private timer: ReturnType<typeof setTimeout> | undefined;
  private readonly backoff = new Backoff();
  private stopped = false;
  /** Tries in a row that failed before the socket opened. */
  private unopened = 0;
  state: LinkState = { kind: 'connecting', attempt: 0 };

  constructor(
    private readonly url: () => string,
    private readonly hooks: LinkHooks,
  ) {
    this.connect();
  }

  get open(): boolean {
    return this.ws !== undefined && this.ws.readyState === WebSocket.OPEN;
  }

  send(text: string): boolean {
    if (!this.open) return false;
    this.ws!.send(text);
    return true;
  }

  /** Retry now instead of waiting out the back-off. */
  retryNow(): void {
    if (this.stopped || this.state.kind !== 'waiting') return;
    clearTimeout(this.timer);
    this.connect();
  }

  stop(): void {
    this.stopped = true;
    clearTimeout(this.timer);
    const ws = this.ws;
    this.ws = undefined;
    if (ws) {
      ws.onopen = ws.onclose = ws.onerror = ws.onmessage = null;
      ws.close();
    }
    this.set({ kind: 'stopped' });
  }

  private set(s: LinkState): void {
    this.state = s;
    this.hooks.changed(s);
  }

  private connect(): void {
    if (this.stopped) return;
    this.set({ kind: 'connecting', attempt: this.backoff.attempts });
    let ws: WebSocket;
    try {
      ws = new WebSocket(this.url());
    } catch (e) {
      this.fail(String(e));
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.unopened = 0;
      this.backoff.opened(performance.now());
      this.set({ kind: 'open', since: performance.now() });
      this.hooks.opened();
    };
    ws.onmessage = (e) => {
      if (typeof e.data === 'string') this.hooks.message(e.data);
    };
    ws.onclose = (e) => {
      const why = e.code === 1000 || e.code === 1005 ? 'closed by the server' : `closed (${e.code}${e.reason ? ' ' + e.reason : ''})`;
      this.fail(why);
    };
    ws.onerror = () => {
      /* onclose follows with the details */
    };
  }

  private fail(why: string): void {
    const ws = this.ws;
    this.ws = undefined;
    if (ws) ws.onopen = ws.onclose = ws.onerror = ws.onmessage = null;
    if (this.stopped) return;
    if (this.state.kind !== 'open') this.unopened++;
    const delay = this.backoff.failed(performance.now());
    this.set({ kind: 'waiting', retryAt: performance.now() + delay, attempt: this.backoff.attempts, why });
    this.hooks.closed(why, this.unopened);
    this.timer = setTimeout(() => this.connect(), delay);
  }
}
