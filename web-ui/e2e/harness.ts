// The end-to-end harness: a real msmr-server (MSMR_SERVER_BIN, default
// ../target/debug/msmr-server) with simulated robots on a free port, a temporary config with
// one token per role and a temporary data directory; the page's base URL (the server itself
// when it serves the page at `/`, else a `vite preview` of dist/ proxying /api to it); headless
// Debian Chromium through playwright-core; and small helpers (API calls, polling, screenshots).
import { spawn, spawnSync, type ChildProcess } from 'node:child_process';
import { mkdirSync, mkdtempSync, readFileSync, rmSync, writeFileSync, existsSync } from 'node:fs';
import { createServer } from 'node:net';
import { tmpdir } from 'node:os';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium, type Browser } from 'playwright-core';

export const WEB_UI = resolve(dirname(fileURLToPath(import.meta.url)), '..');
export const SERVER_BIN = resolve(WEB_UI, process.env.MSMR_SERVER_BIN ?? '../target/debug/msmr-server');
export const SCREENSHOTS = resolve(WEB_UI, process.env.MSMR_SCREENSHOTS ?? '../target/ui-screenshots');
export const CHROMIUM = process.env.CHROMIUM_BIN ?? '/usr/bin/chromium';

export const TOKENS = {
  operator: 'op-e2e-token',
  /** A second operator (`operator-2`), for leases and e-stops that are someone else's. */
  operator2: 'op2-e2e-token',
  viewer: 'view-e2e-token',
  admin: 'admin-e2e-token',
};

export interface Server {
  origin: string;
  dataDir: string;
  proc: ChildProcess;
  output: () => string;
  stop(): Promise<void>;
}

/** Starts a server; `bind` defaults to a free port (give the old origin's port to restart one);
 * `extraConfig`: more lines of its config file (e.g. a `[recorder]` table). */
export async function startServer(simRobots = 1, bind = '127.0.0.1:0', extraConfig: string[] = []): Promise<Server> {
  if (!existsSync(SERVER_BIN)) throw new Error(`no server binary at ${SERVER_BIN} (set MSMR_SERVER_BIN)`);
  const dir = mkdtempSync(join(tmpdir(), 'msmr-e2e-'));
  const dataDir = join(dir, 'data');
  const config = join(dir, 'server.toml');
  writeFileSync(
    config,
    [
      '[tokens]',
      `operator = ["${TOKENS.operator}", "${TOKENS.operator2}"]`,
      `viewer = ["${TOKENS.viewer}"]`,
      `admin = ["${TOKENS.admin}"]`,
      '[zenoh]',
      'multicast_scouting = false',
      ...extraConfig,
      '',
    ].join('\n'),
  );
  const proc = spawn(SERVER_BIN, ['--config', config, '--bind', bind, '--sim-robots', String(simRobots), '--data-dir', dataDir], {
    stdio: ['ignore', 'pipe', 'pipe'],
  });
  let out = '';
  proc.stdout!.on('data', (d) => (out += d));
  proc.stderr!.on('data', (d) => (out += d));
  const origin = await new Promise<string>((res, rej) => {
    const timer = setTimeout(() => rej(new Error(`server printed no URL in 30 s:\n${out}`)), 30_000);
    const check = () => {
      // "msmr-server on http://127.0.0.1:PORT/" with ?token= or #token= or nothing after it.
      const m = /(https?:\/\/[0-9A-Za-z.:[\]-]+)\/?(?:[?#]token=\S*)?/.exec(out);
      if (m) {
        clearTimeout(timer);
        res(m[1]);
      }
    };
    proc.stdout!.on('data', check);
    proc.on('exit', (code) => rej(new Error(`server exited (${code}):\n${out}`)));
    check();
  });
  return {
    origin,
    dataDir,
    proc,
    output: () => out,
    async stop() {
      if (proc.exitCode === null) {
        proc.kill('SIGTERM');
        await new Promise<void>((r) => {
          const t = setTimeout(() => {
            proc.kill('SIGKILL');
            r();
          }, 10_000);
          proc.on('exit', () => {
            clearTimeout(t);
            r();
          });
        });
      }
      rmSync(dir, { recursive: true, force: true });
    },
  };
}

async function freePort(): Promise<number> {
  return new Promise((res, rej) => {
    const s = createServer();
    s.listen(0, '127.0.0.1', () => {
      const a = s.address();
      const port = typeof a === 'object' && a ? a.port : 0;
      s.close(() => res(port));
    });
    s.on('error', rej);
  });
}

export interface PageHost {
  base: string;
  mode: 'server' | 'vite-preview';
  /** Why the preview serves the page although the server embeds one (its page is stale). */
  why?: string;
  stop(): Promise<void>;
}

/** Where the page is: the server itself once it embeds the page, else a vite preview of
 * dist/. `MSMR_E2E_PAGE=server` insists on a server that embeds the page, `=preview` on
 * dist/. An embedded page that is not the one in dist/ (`npm run test:e2e` builds dist/ from
 * the sources first; the server embeds the page of its own last build, and only `cargo
 * build` refreshes it) is stale: testing it would test old code, so the current dist/ is
 * served by the preview instead, under the same CSP, and the log says so. */
export async function pageHost(server: Server): Promise<PageHost> {
  const want = process.env.MSMR_E2E_PAGE ?? 'auto';
  const res = await fetch(`${server.origin}/`).catch(() => undefined);
  const type = res?.headers.get('content-type') ?? '';
  const body = res ? await res.text() : '';
  const embedded = !!res?.ok && type.startsWith('text/html') && body.includes('id="app"');
  if (want === 'server' && !embedded) throw new Error(`MSMR_E2E_PAGE=server, but GET / answers ${res?.status} ${type}`);
  const built = join(WEB_UI, 'dist', 'index.html');
  // The same sources build the same index.html (its asset names are content hashes).
  const stale = embedded && existsSync(built) && readFileSync(built, 'utf8') !== body;
  let why: string | undefined;
  if (embedded && want !== 'preview' && !stale) {
    return { base: server.origin, mode: 'server', stop: async () => {} };
  }
  if (stale && want !== 'preview') {
    why = `the page embedded in ${SERVER_BIN} is not the one in dist/ (built before the current sources; rebuild the server to embed it)`;
    console.warn(`e2e: ${why}: testing dist/ through vite preview under the server's CSP`);
  }
  if (!existsSync(built)) {
    const b = spawnSync('npx', ['vite', 'build'], { cwd: WEB_UI, encoding: 'utf8' });
    if (b.status !== 0) throw new Error(`vite build failed:\n${b.stdout}\n${b.stderr}`);
  }
  process.env.MSMR_API = server.origin;
  const { preview } = await import('vite');
  const { CSP } = await import('../vite.config');
  const port = await freePort();
  const p = await preview({
    root: WEB_UI,
    configFile: join(WEB_UI, 'vite.config.ts'),
    // Proxy errors while the server restarts (the reconnect test) are expected noise.
    logLevel: 'silent',
    preview: {
      host: '127.0.0.1',
      port,
      strictPort: true,
      proxy: { '/api': { target: server.origin, ws: true, changeOrigin: false } },
      headers: { 'Content-Security-Policy': CSP },
    },
  });
  return {
    base: `http://127.0.0.1:${port}`,
    mode: 'vite-preview',
    why,
    stop: async () => {
      await p.close();
    },
  };
}

export const CHROMIUM_FLAGS = [
  '--headless',
  '--no-sandbox',
  '--disable-gpu',
  '--disable-quic',
  '--no-first-run',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
];

/** Headless Debian Chromium; playwright-core gives each launch a fresh user data dir. */
export async function launchBrowser(): Promise<Browser> {
  return chromium.launch({ executablePath: CHROMIUM, headless: true, args: CHROMIUM_FLAGS });
}

export function api(server: Server, token = TOKENS.operator) {
  const call = async <T>(method: string, path: string, body?: unknown): Promise<{ status: number; json: T }> => {
    const headers: Record<string, string> = { Authorization: `Bearer ${token}` };
    if (body !== undefined) headers['Content-Type'] = 'application/json';
    const r = await fetch(`${server.origin}${path}`, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    const text = await r.text();
    let json: unknown = undefined;
    try {
      json = JSON.parse(text);
    } catch {
      json = text;
    }
    return { status: r.status, json: json as T };
  };
  return {
    call,
    get: <T>(path: string) => call<T>('GET', path),
    async json<T>(path: string): Promise<T> {
      const r = await call<T>('GET', path);
      if (r.status !== 200) throw new Error(`GET ${path}: ${r.status} ${JSON.stringify(r.json)}`);
      return r.json;
    },
  };
}

/** Polls `fn` until it returns a truthy value; throws with `what` after `timeoutMs`. */
export async function waitFor<T>(what: string, fn: () => Promise<T> | T, timeoutMs = 10_000, everyMs = 20): Promise<NonNullable<T>> {
  const end = Date.now() + timeoutMs;
  let last: unknown;
  for (;;) {
    try {
      const v = await fn();
      if (v) return v as NonNullable<T>;
      last = v;
    } catch (e) {
      last = e;
    }
    if (Date.now() > end) throw new Error(`timed out after ${timeoutMs} ms waiting for ${what} (last: ${String(last)})`);
    await new Promise((r) => setTimeout(r, everyMs));
  }
}

/** Checks that `fn` stays truthy for `forMs`, polling; throws at the first falsy reading. */
export async function holdsFor(what: string, fn: () => Promise<boolean> | boolean, forMs: number, everyMs = 25): Promise<void> {
  const end = Date.now() + forMs;
  while (Date.now() < end) {
    if (!(await fn())) throw new Error(`${what} stopped holding`);
    await new Promise((r) => setTimeout(r, everyMs));
  }
}

export function screenshotPath(name: string): string {
  mkdirSync(SCREENSHOTS, { recursive: true });
  return join(SCREENSHOTS, `${name}.png`);
}

/** `msmr-server log export FILE --topic T` as parsed JSON lines. */
export function exportTopic(file: string, topic: string): { message: Record<string, unknown> }[] {
  const r = spawnSync(SERVER_BIN, ['log', 'export', file, '--topic', topic], { encoding: 'utf8' });
  if (r.status !== 0) throw new Error(`log export failed: ${r.stderr}`);
  return r.stdout
    .split('\n')
    .filter((l) => l.trim())
    .map((l) => JSON.parse(l));
}
