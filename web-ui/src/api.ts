// The HTTP API client: same-origin relative URLs, the token as a Bearer header, JSON bodies
// with Content-Type: application/json (bodyless POSTs send none), and every failure as an
// ApiError carrying the status and the server's own `{"error"}` message.
import type {
  DownloadLink,
  Gains,
  MarkAnswer,
  MissionAnswer,
  RobotInfo,
  RobotState,
  RobotSummary,
  ServerStats,
  SessionEvent,
  SessionInfo,
  SessionStats,
  Track,
  WhoAmI,
} from './types';

export class ApiError extends Error {
  constructor(
    readonly status: number,
    message: string,
    readonly path: string,
  ) {
    super(message);
  }
  /** The endpoint does not exist on this server (yet). */
  get missing(): boolean {
    return this.status === 404 || this.status === 405;
  }
  /** The caller gave the request up (its `signal`): no answer is wanted, nothing to report. */
  get cancelled(): boolean {
    return this.status === 0 && this.message === CANCELLED;
  }
}

const CANCELLED = 'cancelled';

/** The body of `res` as text, `progress` told of each piece as it arrives; `signal` ends the
 * read with an error (whatever the fetch does with it). */
async function bodyText(res: Response, progress: () => void, signal: AbortSignal): Promise<string> {
  if (!res.body) return res.text();
  const reader = res.body.getReader();
  const stop = () => void reader.cancel().catch(() => {});
  signal.addEventListener('abort', stop, { once: true });
  const decoder = new TextDecoder();
  const parts: string[] = [];
  try {
    for (;;) {
      const { done, value } = await reader.read();
      if (signal.aborted) throw new Error('aborted');
      if (done) break;
      progress();
      parts.push(decoder.decode(value, { stream: true }));
    }
  } finally {
    signal.removeEventListener('abort', stop);
  }
  parts.push(decoder.decode());
  return parts.join('');
}

export type Fetch = (input: string, init?: RequestInit) => Promise<Response>;

export class Api {
  constructor(
    private token: string,
    private readonly fetchFn: Fetch = (i, init) => fetch(i, init),
    /** Told about every 401, so the page can ask for another token. */
    private readonly unauthorized: () => void = () => {},
  ) {}

  setToken(t: string): void {
    this.token = t;
  }

  /** One call; no answer, or a pause of its body, of `timeoutMs` is an ApiError with status 0
   * (a long answer streamed at a slow link's pace is waited for as long as it keeps coming).
   * `signal` gives it up (the download stops; an ApiError that is `cancelled`). */
  async request<T>(method: string, path: string, body?: unknown, timeoutMs = 10_000, signal?: AbortSignal): Promise<T> {
    if (signal?.aborted) throw new ApiError(0, CANCELLED, path);
    const headers: Record<string, string> = { Authorization: `Bearer ${this.token}`, Accept: 'application/json' };
    const abort = new AbortController();
    let timedOut = false;
    let timer: ReturnType<typeof setTimeout> | undefined;
    const wait = () => {
      clearTimeout(timer);
      timer = setTimeout(() => {
        timedOut = true;
        abort.abort();
      }, timeoutMs);
    };
    wait();
    const giveUp = () => abort.abort();
    signal?.addEventListener('abort', giveUp, { once: true });
    const init: RequestInit = { method, headers, cache: 'no-store', signal: abort.signal };
    if (body !== undefined) {
      headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(body);
    }
    let res: Response;
    let text: string;
    try {
      res = await this.fetchFn(path, init);
      text = await bodyText(res, wait, abort.signal);
    } catch (e) {
      if (!timedOut && signal?.aborted) throw new ApiError(0, CANCELLED, path);
      const why = timedOut ? `no answer in ${timeoutMs / 1000} s` : `server unreachable (${e instanceof Error ? e.message : String(e)})`;
      throw new ApiError(0, why, path);
    } finally {
      clearTimeout(timer);
      signal?.removeEventListener('abort', giveUp);
    }
    let json: unknown = undefined;
    try {
      json = text ? JSON.parse(text) : undefined;
    } catch {
      /* not JSON */
    }
    if (!res.ok) {
      if (res.status === 401) this.unauthorized();
      const msg =
        json && typeof json === 'object' && typeof (json as { error?: unknown }).error === 'string'
          ? (json as { error: string }).error
          : text.slice(0, 200) || res.statusText || `HTTP ${res.status}`;
      throw new ApiError(res.status, msg, path);
    }
    return json as T;
  }

  robots = () => this.request<RobotSummary[]>('GET', '/api/robots');
  whoami = () => this.request<WhoAmI>('GET', '/api/whoami');
  state = (id: string) => this.request<RobotState>('GET', `/api/robots/${enc(id)}/state`);
  info = (id: string) => this.request<RobotInfo>('GET', `/api/robots/${enc(id)}/info`);
  /** E-stop: a short timeout, so that a stuck request is reported (and retried) at once. */
  estop = (id: string) => this.request<{ robot: string; estop: boolean }>('POST', `/api/robots/${enc(id)}/estop`, undefined, 2000);
  /** Answers once the robot has left its e-stop (`confirmed`), or after 1 s without that. With
   * `epoch` (the robot's `estop.epoch` the operator saw), only that e-stop is released: a newer
   * one stands (409). */
  release = (id: string, epoch?: number) =>
    this.request<{ robot: string; estop: boolean; confirmed?: boolean }>(
      'POST',
      `/api/robots/${enc(id)}/estop/release${epoch === undefined ? '' : `?epoch=${epoch}`}`,
    );
  gains = (id: string, g: Gains) => this.request<{ accepted: boolean; gains: Gains }>('PUT', `/api/robots/${enc(id)}/gains`, g);
  mark = (id: string, note: string) => this.request<MarkAnswer>('POST', `/api/robots/${enc(id)}/mark`, { note });
  /** Starts a mission (a running one ends first): the robot's recording goes on in a new file
   * named after it. */
  startMission = (id: string, name: string) => this.request<MissionAnswer>('POST', `/api/robots/${enc(id)}/mission`, { name });
  endMission = (id: string) => this.request<MissionAnswer>('DELETE', `/api/robots/${enc(id)}/mission`);
  stats = () => this.request<ServerStats>('GET', '/api/stats');
  dropLease = (id: string) => this.request<{ released: boolean }>('DELETE', `/api/robots/${enc(id)}/lease`);
  preview = (id: string, cmd: { v: number; omega: number }) =>
    this.request<unknown>('POST', `/api/robots/${enc(id)}/preview`, cmd);

  // Sessions (the review page).
  // (Each read takes a `signal`: the review page gives up what it no longer shows.)
  sessions = (signal?: AbortSignal) => this.request<SessionInfo[]>('GET', '/api/sessions', undefined, undefined, signal);
  sessionSummary = (id: string, signal?: AbortSignal) =>
    this.request<SessionStats>('GET', `/api/sessions/${enc(id)}/summary`, undefined, 30_000, signal);
  /** Columns over [from_ns, to_ns] (default: the whole session), at most `max_points` rows. */
  sessionTrack = (id: string, q: { from_ns?: number; to_ns?: number; max_points?: number } = {}, signal?: AbortSignal) =>
    this.request<Track>('GET', `/api/sessions/${enc(id)}/track${query(q)}`, undefined, 60_000, signal);
  /** The session's events of `kinds` (none or empty: every kind), in order, after the first
   * `offset` of those (the ones a reader holds); with `window`, only those in it (log time, ns,
   * both ends included), `offset` counting among those. */
  sessionEvents = (
    id: string,
    offset = 0,
    kinds?: readonly string[],
    window?: { from_ns: number; to_ns: number },
    signal?: AbortSignal,
  ) =>
    this.request<SessionEvent[]>(
      'GET',
      `/api/sessions/${enc(id)}/events${query({
        kinds: kinds?.length ? kinds.join(',') : undefined,
        from_ns: window?.from_ns,
        to_ns: window?.to_ns,
        offset: offset || undefined,
      })}`,
      undefined,
      30_000,
      signal,
    );
  sessionLink = (id: string) => this.request<DownloadLink>('POST', `/api/sessions/${enc(id)}/link`);
  /** The Foxglove layout for the session's robot (JSON, saved by the page as a file). */
  sessionLayout = (id: string) => this.request<unknown>('GET', `/api/sessions/${enc(id)}/foxglove-layout`, undefined, 30_000);
}

/** `?a=1&b=2` of the defined, finite entries ('' when none); integers written without exponent. */
export function query(q: Record<string, number | string | undefined>): string {
  const parts: string[] = [];
  for (const [k, v] of Object.entries(q)) {
    if (v === undefined || (typeof v === 'number' && !Number.isFinite(v))) continue;
    const text = typeof v === 'number' ? (Number.isInteger(v) ? BigInt(v).toString() : String(v)) : v;
    parts.push(`${encodeURIComponent(k)}=${encodeURIComponent(text)}`);
  }
  return parts.length ? `?${parts.join('&')}` : '';
}

const enc = encodeURIComponent;
