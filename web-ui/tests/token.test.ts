import { describe, expect, it } from 'vitest';
import { adoptToken, hashWithoutToken, tokenFromHash, type TokenStore } from '../src/token';
import { Api, ApiError } from '../src/api';
import { socketUrl } from '../src/socket';

describe('token from the fragment', () => {
  it('reads #token= and keeps the rest of the fragment', () => {
    expect(tokenFromHash('#token=abc')).toBe('abc');
    expect(tokenFromHash('#x=1&token=a%2Bb')).toBe('a+b');
    expect(tokenFromHash('')).toBeUndefined();
    expect(tokenFromHash('#token=')).toBeUndefined();
    expect(hashWithoutToken('#x=1&token=abc')).toBe('#x=1');
    expect(hashWithoutToken('#token=abc')).toBe('');
  });

  it('moves the token into the store and out of the address bar', () => {
    let stored: string | undefined;
    const store: TokenStore = { get: () => stored, set: (t) => (stored = t), clear: () => (stored = undefined) };
    const replaced: string[] = [];
    const loc = { hash: '#token=T1', pathname: '/', search: '' } as Location;
    const hist = { state: null, replaceState: (_s: unknown, _t: string, url: string) => replaced.push(url) } as unknown as History;
    expect(adoptToken(store, loc, hist)).toBe('T1');
    expect(replaced).toEqual(['/']);
    // No fragment the next time: the stored token is used and the address is left alone.
    expect(adoptToken(store, { hash: '', pathname: '/', search: '' } as Location, hist)).toBe('T1');
    expect(replaced.length).toBe(1);
  });
});

describe('Api', () => {
  it('sends the Bearer header, and a JSON content type only with a body', async () => {
    const calls: { url: string; init: RequestInit }[] = [];
    const fake = async (url: string, init?: RequestInit) => {
      calls.push({ url, init: init! });
      return new Response('{"accepted":true,"gains":{"kp":1,"ki":0,"kd":0}}', { status: 200 });
    };
    const api = new Api('tok', fake);
    await api.gains('sim-1', { kp: 1, ki: 0, kd: 0 });
    await api.estop('sim-1');
    const h0 = calls[0].init.headers as Record<string, string>;
    expect(calls[0].url).toBe('/api/robots/sim-1/gains');
    expect(calls[0].init.method).toBe('PUT');
    expect(h0.Authorization).toBe('Bearer tok');
    expect(h0['Content-Type']).toBe('application/json');
    expect(JSON.parse(calls[0].init.body as string)).toEqual({ kp: 1, ki: 0, kd: 0 });
    const h1 = calls[1].init.headers as Record<string, string>;
    expect(calls[1].init.body).toBeUndefined();
    expect(h1['Content-Type']).toBeUndefined();
  });

  it('turns error answers into ApiError with the server message', async () => {
    let unauthorized = 0;
    const api = new Api(
      't',
      async (url) =>
        url.endsWith('whoami')
          ? new Response('{"error":"no endpoint GET /api/whoami"}', { status: 404 })
          : new Response('{"error":"bad token"}', { status: 401 }),
      () => unauthorized++,
    );
    const e = await api.whoami().catch((x) => x);
    expect(e).toBeInstanceOf(ApiError);
    expect(e.status).toBe(404);
    expect(e.missing).toBe(true);
    expect(e.message).toContain('whoami');
    await api.robots().catch(() => {});
    expect(unauthorized).toBe(1);
  });

  it('a request with no answer fails after its timeout', async () => {
    const never = (_url: string, init?: RequestInit) =>
      new Promise<Response>((_res, rej) => init?.signal?.addEventListener('abort', () => rej(new Error('aborted'))));
    const api = new Api('t', never);
    const t0 = Date.now();
    const e = (await api.request('POST', '/api/robots/sim-1/estop', undefined, 50).catch((x) => x)) as ApiError;
    expect(e).toBeInstanceOf(ApiError);
    expect(e.status).toBe(0);
    expect(e.message).toMatch(/no answer/);
    expect(Date.now() - t0).toBeLessThan(1000);
  });

  it('a request given up by its signal stops its fetch and is cancelled, not a failure', async () => {
    const signals: AbortSignal[] = [];
    const never = (_url: string, init?: RequestInit) =>
      new Promise<Response>((_res, rej) => {
        signals.push(init!.signal!);
        init?.signal?.addEventListener('abort', () => rej(new Error('aborted')));
      });
    const api = new Api('t', never);
    const give = new AbortController();
    const asked = api.sessionEvents('s', 0, ['fault'], { from_ns: 1, to_ns: 2 }, give.signal).catch((x) => x);
    await Promise.resolve();
    expect(signals).toHaveLength(1);
    expect(signals[0].aborted).toBe(false);
    give.abort();
    const e = (await asked) as ApiError;
    expect(e).toBeInstanceOf(ApiError);
    expect(e.cancelled).toBe(true);
    expect(signals[0].aborted).toBe(true);
    // Given up before it began: no fetch at all.
    const late = (await api.sessionTrack('s', {}, give.signal).catch((x) => x)) as ApiError;
    expect(late.cancelled).toBe(true);
    expect(signals).toHaveLength(1);
    // A timeout is still a failure, not a cancel.
    const slow = (await api.request('GET', '/x', undefined, 20, new AbortController().signal).catch((x) => x)) as ApiError;
    expect(slow.cancelled).toBe(false);
    expect(slow.message).toMatch(/no answer/);
  });

  it('an answer that keeps coming is waited for past the timeout; one that stops is not', async () => {
    // 6 pieces 30 ms apart: 150 ms in all, against a timeout of 80 ms.
    // (As a browser's fetch does, an abort errors the body.)
    const trickle = (pieces: string[], stallAfter = Infinity) => async (_url: string, init?: RequestInit) => {
      let i = 0;
      const body = new ReadableStream<Uint8Array>({
        start(c) {
          init?.signal?.addEventListener('abort', () => c.error(new Error('aborted')));
        },
        async pull(c) {
          if (i >= pieces.length) return c.close();
          const pause = i >= stallAfter ? 10_000 : 30;
          await new Promise((r) => setTimeout(r, pause));
          c.enqueue(new TextEncoder().encode(pieces[i++]));
        },
      });
      return new Response(body, { status: 200 });
    };
    const pieces = ['[1,', '2,', '3,', '4,', '5,', '6]'];
    const slow = new Api('t', trickle(pieces));
    const t0 = Date.now();
    expect(await slow.request('GET', '/api/sessions/s/events', undefined, 80)).toEqual([1, 2, 3, 4, 5, 6]);
    expect(Date.now() - t0).toBeGreaterThanOrEqual(150);
    // The same answer pausing after its third piece: a timeout.
    const stalled = new Api('t', trickle(pieces, 3));
    const e = (await stalled.request('GET', '/api/sessions/s/events', undefined, 80).catch((x) => x)) as ApiError;
    expect(e).toBeInstanceOf(ApiError);
    expect(e.message).toMatch(/no answer/);
  });

  it('builds socket URLs with the token as the query', () => {
    expect(socketUrl({ protocol: 'http:', host: '127.0.0.1:8080' }, '/api/robots/sim-1/telemetry', 'a b')).toBe(
      'ws://127.0.0.1:8080/api/robots/sim-1/telemetry?token=a%20b',
    );
    expect(socketUrl({ protocol: 'https:', host: 'h' }, '/x', 't')).toBe('wss://h/x?token=t');
  });
});
