// The review page (/sessions, /sessions/{id}) in a real browser. Against a real msmr-server
// with one simulated robot: a session just recorded (driven through the HTTP API, with a turn,
// a mark and an e-stop) is listed; the slider moves the chain; a click on an event seeks to it;
// the plots show the joint error; the mark appears at its place. Then an hour-long session
// (180,000 states, served by the test through request routing, decimated as the server does)
// is drawn from the overview, and a zoomed window fetched at full resolution; and the same
// hour with a fault flapping at the control rate for 50 minutes (300,000 events), read by kind:
// the flood only once its toggle is switched on.
import { afterAll, beforeAll, describe, expect, it } from 'vitest';
import type { Browser, BrowserContext, Page, Route } from 'playwright-core';
import { api, launchBrowser, pageHost, screenshotPath, startServer, TOKENS, waitFor, type PageHost, type Server } from './harness';
import { eventsAnswer, syntheticSession, type Synthetic } from './synthetic';
import { formatClock } from '../src/review/sessions';
import { EVENT_ROW_PX } from '../src/review/eventlist';
import type { SessionEvent, SessionInfo, Track } from '../src/types';

const ROBOT = 'sim-1';
const NOTE = 'weld crack e2e';

let server: Server;
let host: PageHost;
let browser: Browser;
let context: BrowserContext;
let page: Page;
let session: SessionInfo;
let markAnswer: { x: number; y: number; note: string };
/** Whether this server has the review endpoints (issue 11). */
let hasEndpoints = false;

const op = () => api(server);
const sleep = (ms: number) => new Promise((r) => setTimeout(r, ms));

/** Drives through the HTTP API for `ms` at (v, omega), a command every 100 ms. */
async function drive(v: number, omega: number, ms: number): Promise<void> {
  const end = Date.now() + ms;
  while (Date.now() < end) {
    const r = await op().call('POST', `/api/robots/${ROBOT}/cmd`, { v, omega });
    if (r.status !== 200) throw new Error(`cmd: ${r.status} ${JSON.stringify(r.json)}`);
    await sleep(100);
  }
}

const review = <T>(fn: string) => page.evaluate(`(() => { const v = window.msmrReview.view(); return ${fn}; })()`) as Promise<T>;

/** Sets the time slider as a user would (an input event). */
async function setSlider(p: Page, s: number): Promise<void> {
  await p.evaluate((v) => {
    const el = document.getElementById('time-slider') as HTMLInputElement;
    el.value = String(v);
    el.dispatchEvent(new Event('input', { bubbles: true }));
  }, s);
}

/** Resolves after the page's next animation frame has been drawn. */
async function nextFrame(p: Page): Promise<void> {
  await p.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r(null)))));
}

/** A cheap fingerprint of the path view's pixels. */
async function canvasHash(p: Page): Promise<number> {
  return p.evaluate(() => {
    const c = document.getElementById('review-path') as HTMLCanvasElement;
    const d = c.getContext('2d')!.getImageData(0, 0, c.width, c.height).data;
    let h = 0;
    for (let i = 0; i < d.length; i += 16) h = (h * 31 + d[i] + d[i + 1] * 7 + d[i + 2] * 13) >>> 0;
    return h;
  });
}

async function newPage(token = TOKENS.viewer, path = '/sessions'): Promise<{ context: BrowserContext; page: Page }> {
  const c = await browser.newContext({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1, acceptDownloads: true });
  await c.addInitScript(() => {
    const csp: string[] = [];
    (window as unknown as { __csp: string[] }).__csp = csp;
    document.addEventListener('securitypolicyviolation', (e) => csp.push(`${e.violatedDirective} ${e.blockedURI}`));
  });
  const p = await c.newPage();
  p.on('pageerror', (e) => console.error('page error:', e.message));
  await p.goto(`${host.base}${path}#token=${encodeURIComponent(token)}`);
  return { context: c, page: p };
}

beforeAll(async () => {
  server = await startServer(1);
  host = await pageHost(server);
  console.log(`page served by ${host.mode} at ${host.base}; server ${server.origin}${host.why ? ` (${host.why})` : ''}`);
  browser = await launchBrowser();
  await waitFor('the robot online', async () => {
    const r = await op().json<{ id: string; online: boolean }[]>('/api/robots');
    return r.some((x) => x.id === ROBOT && x.online);
  }, 20_000);
  // Straight, then a turn with a mark in it, then an e-stop and its release.
  await drive(0.1, 0, 1500);
  await drive(0.08, 0.5, 1500);
  const mk = await op().call<{ x: number; y: number; note: string }>('POST', `/api/robots/${ROBOT}/mark`, { note: NOTE });
  expect(mk.status).toBe(200);
  markAnswer = mk.json;
  await drive(0.08, 0.5, 1500);
  await drive(0, 0, 300);
  expect((await op().call('POST', `/api/robots/${ROBOT}/estop`)).status).toBe(200);
  await sleep(300);
  expect((await op().call('POST', `/api/robots/${ROBOT}/estop/release`)).status).toBe(200);
  // The recorder flushes every 500 ms: wait until the file has the release.
  session = await waitFor('the release in the recording', async () => {
    const list = await op().json<SessionInfo[]>('/api/sessions');
    const s = list.filter((x) => x.robot === ROBOT).at(-1);
    if (!s) return undefined;
    const events = await op().get<SessionEvent[]>(`/api/sessions/${s.id}/events?kinds=estop`);
    return events.status === 200 && events.json.some((e) => /released/.test(e.detail)) ? s : undefined;
  }, 10_000, 100);
  expect(session).toBeTruthy();
  hasEndpoints = (await op().get(`/api/sessions/${session.id}/summary`)).status === 200;
  if (!hasEndpoints) console.warn('this server has no /api/sessions/{id}/summary: the tests of the session page fail until it does');
  ({ context, page } = await newPage());
});

afterAll(async () => {
  await context?.close();
  await browser?.close();
  await host?.stop();
  await server?.stop();
});

describe('review page, real server', () => {
  it('the live page links to the review, and the list shows the session just recorded', async () => {
    const live = await newPage(TOKENS.operator, '/');
    try {
      const link = live.page.locator('#review-link');
      await link.waitFor({ timeout: 10_000 });
      expect(await link.getAttribute('href')).toBe('/sessions');
      await link.click();
      await live.page.locator(`tr[data-session="${session.id}"]`).waitFor({ timeout: 10_000 });
      expect(new URL(live.page.url()).pathname).toBe('/sessions');
    } finally {
      await live.context.close();
    }
    const row = page.locator(`tr[data-session="${session.id}"]`);
    await row.waitFor({ timeout: 10_000 });
    expect(await row.locator('td').first().textContent()).toBe(ROBOT);
    expect(await row.textContent()).toMatch(/recording/);
    if (hasEndpoints) {
      // The summary's figures: a distance driven and one e-stop and one mark.
      await waitFor('the summary in the row', async () => !(await row.textContent())?.includes('…'), 10_000);
      const cells = await row.locator('td').allTextContents();
      console.log(`list row: ${cells.join(' | ')}`);
      // No mission: the Mission column says so.
      expect(cells[1]).toBe('—');
      expect(cells[4]).toMatch(/\d/);
      // One e-stop (however many events it made: engaged, latched, the mode change, released).
      expect(cells[7]).toBe('1');
      expect(cells[9]).toBe('1');
    }
    // The filter by robot.
    await page.selectOption('#filter-robot', ROBOT);
    expect(await page.locator('tr.session-row').count()).toBeGreaterThanOrEqual(1);
    await page.screenshot({ path: screenshotPath('2x-01-sessions') });
  });

  it('a session opens; the slider moves the chain', async () => {
    await page.locator(`tr[data-session="${session.id}"] a`).click();
    expect(new URL(page.url()).pathname).toBe(`/sessions/${session.id}`);
    await waitFor('the track loaded', () => review<boolean>('!!v && !!v.overview() && v.overview().t_ns.length > 10'), 15_000);
    const end = await review<number>('v.end()');
    expect(end).toBeGreaterThan(4);
    await setSlider(page, 0);
    await waitFor('the cursor at the start', async () => Math.abs(await review<number>('v.time()')) < 1e-6, 3000);
    await nextFrame(page);
    const at0 = await review<{ x: number; y: number }>('v.state().modules[0]');
    const h0 = await canvasHash(page);
    await page.screenshot({ path: screenshotPath('2x-02-session-start') });
    await setSlider(page, end);
    await waitFor('the cursor at the end', async () => Math.abs((await review<number>('v.time()')) - end) < 1e-6, 3000);
    const h1 = await waitFor('the path drawn at the end', async () => {
      const h = await canvasHash(page);
      return h !== h0 ? h : undefined;
    }, 3000);
    const atEnd = await review<{ x: number; y: number }>('v.state().modules[0]');
    console.log(`front at 0 s: (${at0.x.toFixed(3)}, ${at0.y.toFixed(3)}); at ${end.toFixed(1)} s: (${atEnd.x.toFixed(3)}, ${atEnd.y.toFixed(3)})`);
    expect(Math.hypot(atEnd.x - at0.x, atEnd.y - at0.y)).toBeGreaterThan(0.2);
    expect(h1).not.toBe(h0);
    // The traces grew with the cursor.
    const lens = await review<number[]>('v.traceLengths()');
    expect(lens[0]).toBeGreaterThan(10);
    // The events were read by kind, those the summary counts (none flooding this session).
    await waitFor('the events read', () => review<boolean>('v.eventQueries().length > 0'), 10_000);
    const reads = await review<string[]>('v.eventQueries()');
    const counted = (await op().json<{ events: Record<string, number> }>(`/api/sessions/${session.id}/summary`)).events;
    console.log(`events read at open: ${reads.join(' ')}; the summary counts ${JSON.stringify(counted)}`);
    expect(reads[0]).toMatch(/^[a-z_]+(,[a-z_]+)*@0$/);
    expect(reads[0].split('@')[0].split(',')).toEqual(expect.arrayContaining(['mark', 'estop']));
    await page.screenshot({ path: screenshotPath('2x-03-session-end') });
  });

  it('the time slider reads out the clock, kept up to date', async () => {
    const end = await review<number>('v.end()');
    const spoken = () => page.locator('#time-slider').getAttribute('aria-valuetext');
    await setSlider(page, 0);
    expect(await spoken()).toBe(`0:00.0 of ${formatClock(end)}`);
    await setSlider(page, 3.25);
    expect(await spoken()).toBe(`${formatClock(3.25)} of ${formatClock(end)}`);
    await page.locator('#play').click();
    await expect.poll(spoken, { timeout: 5000 }).not.toBe(`${formatClock(3.25)} of ${formatClock(end)}`);
    await page.locator('#play').click();
    expect(await spoken()).toBe(`${formatClock(await review<number>('v.time()'))} of ${formatClock(end)}`);
  });

  it('a click on an event seeks the slider to its time', async () => {
    const events = await review<SessionEvent[]>('v.events()');
    const origin = await review<number>('v.origin()');
    console.log(`events: ${events.map((e) => `${e.kind}@${((e.t_ns - origin) / 1e9).toFixed(2)}`).join(', ')}`);
    const k = events.findIndex((e) => e.kind === 'estop');
    expect(k).toBeGreaterThanOrEqual(0);
    await setSlider(page, 0);
    await page.locator(`#events li[data-index="${k}"] button`).click();
    const want = (events[k].t_ns - origin) / 1e9;
    const got = Number(await page.locator('#time-slider').inputValue());
    expect(Math.abs(got - want)).toBeLessThan(1e-6);
    expect(await page.locator(`#events li[data-index="${k}"]`).getAttribute('class')).toMatch(/current/);
  });

  it('the plots show the joint error of the turn', async () => {
    const series = await review<Record<string, (number | null)[]>>('v.plots().series("joint-0")');
    const err = series.error.filter((x): x is number => typeof x === 'number');
    const maxAbs = Math.max(...err.map(Math.abs));
    console.log(`joint 0 error: ${err.length} points, max |error| ${maxAbs.toFixed(3)}°`);
    expect(err.length).toBeGreaterThan(10);
    expect(maxAbs).toBeGreaterThan(0.05);
    // The same as the track's column, in degrees.
    const track = await review<Track>('v.merged()');
    const fromApi = Math.max(...track.joint_error[0].map((x) => Math.abs(x))) * (180 / Math.PI);
    expect(maxAbs).toBeCloseTo(fromApi, 6);
    // The v plot has both asked and in force, and its source bands are teleop/api.
    const v = await review<Record<string, (number | null)[]>>('v.plots().series("v")');
    expect(v['in force v'].some((x) => typeof x === 'number' && x > 0.05)).toBe(true);
    expect(track.source.some((s) => s === 'api')).toBe(true);
    await page.locator('#review-plots').scrollIntoViewIfNeeded();
    await page.screenshot({ path: screenshotPath('2x-04-plots'), fullPage: true });
  });

  it('the mark made live appears at its place', async () => {
    const events = await review<SessionEvent[]>('v.events()');
    const mark = events.find((e) => e.kind === 'mark');
    expect(mark?.detail).toContain(NOTE);
    expect(mark!.pose!.x).toBeCloseTo(markAnswer.x, 6);
    expect(mark!.pose!.y).toBeCloseTo(markAnswer.y, 6);
    await page.evaluate(() => window.scrollTo(0, 0));
    // The flag's pixels (#b00070) just above the mark's place on the canvas.
    const flagPixels = () => page.evaluate(`(() => {
      const v = window.msmrReview.view();
      const path = v.path();
      const [sx, sy] = path.viewport.toScreen(${mark!.pose!.x}, ${mark!.pose!.y});
      const c = document.getElementById('review-path');
      const d = c.getContext('2d').getImageData(Math.round(sx) - 2, Math.round(sy) - 28, 18, 30).data;
      let flag = 0;
      for (let i = 0; i < d.length; i += 4) if (d[i] > 140 && d[i] < 210 && d[i + 1] < 40 && d[i + 2] > 80 && d[i + 2] < 150) flag++;
      return { sx, sy, flag, w: c.clientWidth, h: c.clientHeight };
    })()`) as Promise<{ sx: number; sy: number; flag: number; w: number; h: number }>;
    const px = await waitFor('the mark\'s flag drawn', async () => {
      const seen = await flagPixels();
      return seen.flag > 20 ? seen : undefined;
    }, 3000).catch(() => flagPixels());
    console.log(`mark at screen (${px.sx.toFixed(0)}, ${px.sy.toFixed(0)}) of ${px.w}x${px.h}: ${px.flag} flag pixels`);
    expect(px.sx).toBeGreaterThan(0);
    expect(px.sx).toBeLessThan(px.w);
    expect(px.flag).toBeGreaterThan(20);
    // Clicking the mark's event seeks to it: the chain's front is where the mark was made.
    const k = events.indexOf(mark!);
    const cursor = await review<number>('v.time()');
    await page.locator(`#events li[data-index="${k}"] button`).click();
    await waitFor('the cursor to move to the mark', async () => (await review<number>('v.time()')) !== cursor, 3000);
    const front = await review<{ x: number; y: number }>('v.state().modules[0]');
    const off = Math.hypot(front.x - markAnswer.x, front.y - markAnswer.y);
    console.log(`front at the mark's time is ${(off * 1000).toFixed(1)} mm from the mark`);
    expect(off).toBeLessThan(0.02);
    await page.screenshot({ path: screenshotPath('2x-05-mark') });
  });

  it('play advances the cursor; step moves one state; download gets the file', async () => {
    await setSlider(page, 0);
    await page.selectOption('#speed', '4');
    await page.locator('#play').click();
    await sleep(600);
    const t = await review<number>('v.time()');
    await page.locator('#play').click();
    console.log(`after 0.6 s at 4x: cursor at ${t.toFixed(2)} s`);
    expect(t).toBeGreaterThan(1.2);
    const before = await review<number>('v.time()');
    await page.locator('#step-next').click();
    const after = await waitFor('the step', async () => {
      const t = await review<number>('v.time()');
      return t > before ? t : undefined;
    }, 3000);
    const track = await review<Track>('v.merged()');
    const origin = await review<number>('v.origin()');
    const next = track.t_ns.map((x) => (x - origin) / 1e9).find((x) => x > before + 1e-9)!;
    expect(after).toBeCloseTo(next, 6);
    const [dl] = await Promise.all([page.waitForEvent('download', { timeout: 10_000 }), page.locator('#download').click()]);
    const file = await dl.path();
    const { statSync } = await import('node:fs');
    console.log(`download: ${dl.suggestedFilename()}, ${statSync(file).size} bytes; url ${new URL(dl.url()).pathname}`);
    expect(dl.suggestedFilename()).toBe(`${session.id}.mcap`);
    expect(dl.url()).not.toContain('token');
    expect(statSync(file).size).toBeGreaterThan(1000);
    expect(await page.locator('#foxglove-hint').textContent()).toContain(`/robot/${ROBOT}/tf`);
  });

  it('a download that works clears the banner of one refused before', async () => {
    const banner = page.locator('[data-banner="download"]');
    const link = '**/api/sessions/*/link';
    await page.route(link, (r) => r.fulfill({ status: 503, contentType: 'application/json', body: JSON.stringify({ error: 'recorder unavailable' }) }), { times: 1 });
    try {
      await page.locator('#download').click();
      await banner.waitFor({ timeout: 5000 });
      expect(await banner.textContent()).toMatch(/Download refused: .*recorder unavailable/);
    } finally {
      await page.unroute(link);
    }
    await Promise.all([page.waitForEvent('download', { timeout: 10_000 }), page.locator('#download').click()]);
    await expect.poll(() => banner.count()).toBe(0);
  });

  it('the Foxglove layout downloads as a file: JSON for this robot; the hint says how to use it', async () => {
    const hint = (await page.locator('#foxglove-hint').textContent()) ?? '';
    expect(hint).toMatch(/Open the downloaded \.mcap in Foxglove/);
    expect(hint).toMatch(/import the layout \(Layout menu → Import from file\)/);
    // The session's mission line: this one ran outside any mission.
    expect(await page.locator('#session-mission').textContent()).toMatch(/Mission\s*none/);
    const button = page.locator('#download-layout');
    expect(await button.textContent()).toBe('Foxglove layout');
    const [dl] = await Promise.all([page.waitForEvent('download', { timeout: 10_000 }), button.click()]);
    const { readFileSync } = await import('node:fs');
    const body = readFileSync(await dl.path(), 'utf8');
    console.log(`layout: ${dl.suggestedFilename()}, ${body.length} bytes, from ${dl.url().slice(0, 5)}…`);
    expect(dl.suggestedFilename()).toBe(`${session.id}-foxglove-layout.json`);
    // A Blob object URL: the token never leaves the page in a link.
    expect(dl.url()).toMatch(/^blob:/);
    const layout = JSON.parse(body) as { configById: Record<string, unknown> };
    expect(Object.keys(layout.configById).length).toBeGreaterThan(0);
    // Named for this robot, as the server renames it.
    expect(body).toContain(`${ROBOT}/module_0`);
    // The same JSON as the API's.
    const fromApi = await op().json<unknown>(`/api/sessions/${session.id}/foxglove-layout`);
    expect(layout).toEqual(fromApi);
  });

  it('back goes to the list; no CSP violation', async () => {
    await page.goBack();
    await page.locator(`tr[data-session="${session.id}"]`).waitFor({ timeout: 5000 });
    expect(await page.evaluate('window.__csp')).toEqual([]);
  });
});

describe('review page, a summary the server cannot give', () => {
  it('the list says the figures failed, with the reason, rather than "…" forever', async () => {
    const fresh = await newPage();
    // The server's answer for a file it cannot read (503, a JSON reason).
    await fresh.context.route('**/api/sessions/*/summary', (r) =>
      r.fulfill({ status: 503, contentType: 'application/json', body: JSON.stringify({ error: 'cannot read the session file' }) }),
    );
    try {
      await fresh.page.goto(`${host.base}/sessions#token=${TOKENS.viewer}`);
      const row = fresh.page.locator(`tr[data-session="${session.id}"]`);
      await row.waitFor({ timeout: 10_000 });
      await waitFor('the row says its summary failed', async () => ((await row.textContent()) ?? '').includes('failed'), 10_000);
      const cells = await row.locator('td').allTextContents();
      expect(cells.filter((c) => c === '…')).toEqual([]);
      expect(await row.getAttribute('title')).toMatch(/summary: .*cannot read the session file/);
    } finally {
      await fresh.context.close();
    }
  });

  it('a session opens without its summary: the banner says so, and every event is read, as before the kinds', async () => {
    const c = await browser.newContext({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1 });
    const asked: string[] = [];
    await c.route('**/api/sessions/*/summary', (r) =>
      r.fulfill({ status: 503, contentType: 'application/json', body: JSON.stringify({ error: 'cannot read the session file' }) }),
    );
    try {
      const p = await c.newPage();
      p.on('request', (r) => {
        const u = new URL(r.url());
        if (u.pathname.endsWith('/events')) asked.push(u.pathname + u.search);
      });
      await p.goto(`${host.base}/sessions/${session.id}#token=${TOKENS.viewer}`);
      const banner = p.locator('[data-banner="summary"]');
      await banner.waitFor({ timeout: 10_000 });
      expect(await banner.textContent()).toMatch(/cannot read the session file/);
      await waitFor('the mark listed', async () => (await p.locator('#events li[data-kind="mark"]').count()) > 0, 15_000);
      expect(asked[0]).toBe(`/api/sessions/${session.id}/events`);
      const mine = (await p.evaluate('window.msmrReview.view().events().length')) as number;
      const all = (await op().call<unknown[]>('GET', `/api/sessions/${session.id}/events`)).json;
      // (A recording session: the server's may have one more by now.)
      expect(mine).toBeGreaterThan(0);
      expect(mine).toBeLessThanOrEqual(all.length);
      expect(await p.locator('#events-hidden').textContent()).toBe('');
      // Still recording, its refresh (still without figures) reads on after the events held,
      // not every event again, and holds none twice.
      const listed = (await op().call<{ id: string; end_ns: number | null }[]>('GET', '/api/sessions')).json;
      if (listed.find((s) => s.id === session.id)?.end_ns === null) {
        await waitFor('a refresh', async () => asked.length > 1, 15_000);
        expect(asked[1]).toMatch(new RegExp(`/events\\?offset=${mine}$`));
        const now = (await op().call<unknown[]>('GET', `/api/sessions/${session.id}/events`)).json;
        expect((await p.evaluate('window.msmrReview.view().events().length')) as number).toBeLessThanOrEqual(now.length);
      }
    } finally {
      await c.close();
    }
  });
});

describe("review page, the list's refresh", () => {
  it('keeps the focus and the rows where they were', async () => {
    const fresh = await newPage();
    try {
      const p = fresh.page;
      const link = p.locator(`tr[data-session="${session.id}"] a`);
      await link.waitFor({ timeout: 10_000 });
      await link.focus();
      await p.evaluate(() => {
        const a = document.activeElement as HTMLElement & { kept?: boolean };
        a.kept = true;
        (a.closest('tr') as HTMLElement & { kept?: boolean }).kept = true;
      });
      // Two more reads of the list (every 5 s): the first one's rows and summaries are in by
      // the time the second is asked.
      let polls = 0;
      p.on('request', (r) => {
        if (new URL(r.url()).pathname === '/api/sessions') polls++;
      });
      await waitFor('two reads of the list', () => polls >= 2, 15_000);
      const kept = await p.evaluate((id) => {
        const a = document.activeElement as (HTMLElement & { kept?: boolean }) | null;
        const tr = document.querySelector(`tr[data-session="${id}"]`) as (HTMLElement & { kept?: boolean }) | null;
        return { focus: a?.tagName, link: !!a?.kept, row: !!tr?.kept };
      }, session.id);
      expect(kept).toEqual({ focus: 'A', link: true, row: true });
    } finally {
      await fresh.context.close();
    }
  });
});

describe('review page, a session still recording', () => {
  it('a refresh reads only what was written since: the tail of the track, the events when there are more', async () => {
    const fresh = await newPage(TOKENS.viewer, `/sessions/${session.id}`);
    try {
      const p = fresh.page;
      const rv = <T>(fn: string) => p.evaluate(`(() => { const v = window.msmrReview.view(); return ${fn}; })()`) as Promise<T>;
      const asked: string[] = [];
      p.on('request', (r) => {
        const u = new URL(r.url());
        if (u.pathname.startsWith('/api/sessions')) asked.push(u.pathname + u.search);
      });
      await waitFor('the track loaded', () => rv<boolean>('!!v && !!v.overview() && v.overview().t_ns.length > 10'), 15_000);
      expect(await rv<boolean>('v.recording()')).toBe(true);
      const initial = asked.length;
      const since = () => asked.slice(initial);
      const lastRow = () => rv<number>('v.overview().t_ns.at(-1)');
      const last0 = await lastRow();
      const end0 = await rv<number>('v.end()');
      const lists = () => since().filter((a) => a === '/api/sessions').length;
      await waitFor('two refreshes', async () => lists() >= 2 && (await lastRow()) > last0, 20_000);
      const tracks = since().filter((a) => a.includes('/track'));
      console.log(`two refreshes of a recording session asked: ${since().join(', ')}`);
      // The states after the last row, never the whole session again.
      expect(tracks.length).toBeGreaterThanOrEqual(1);
      for (const t of tracks) expect(t).toMatch(/\/track\?from_ns=\d+&max_points=\d+$/);
      // The events only when the figures count more (another test's lease running out may add
      // one): never at every refresh, as before.
      const eventsAsked = () => since().filter((a) => /\/events(\?|$)/.test(a));
      expect(eventsAsked().length).toBeLessThan(lists());
      expect(await rv<number>('v.end()')).toBeGreaterThan(end0);
      const t = await rv<number[]>('v.overview().t_ns');
      for (let i = 1; i < t.length; i++) expect(t[i]).toBeGreaterThan(t[i - 1]);
      // A mark is an event: the events are read again, by kind; once the page holds some of a
      // kind, only those after them.
      const mark = async (note: string) => {
        expect((await op().call('POST', `/api/robots/${ROBOT}/mark`, { note })).status).toBe(200);
        await waitFor(`the mark "${note}" listed`, () => rv<boolean>(`v.events().some((e) => e.kind === 'mark' && (e.detail ?? '').includes(${JSON.stringify(note)}))`), 20_000);
      };
      await mark('refresh e2e, first');
      const held = await rv<number>('v.events().length');
      expect(held).toBeGreaterThan(0);
      const eventReads = eventsAsked().length;
      // The operator is on the marks' toggle while events come in: it keeps the focus.
      await p.locator('#event-kinds button[data-kind="mark"]').focus();
      await mark('refresh e2e, second');
      expect(await p.evaluate(() => (document.activeElement as HTMLElement | null)?.dataset.kind ?? document.activeElement?.tagName)).toBe('mark');
      const reads = eventsAsked().slice(eventReads);
      console.log(`events read after the second mark: ${reads.join(', ')}`);
      // One kind a read, after those of it the page holds (a kind new to the session from its
      // start: no offset).
      expect(reads.length).toBeGreaterThan(0);
      for (const r of reads) expect(r).toMatch(/\/events\?kinds=[a-z_]+(&offset=[1-9]\d*)?$/);
      expect(reads.some((r) => /\/events\?kinds=mark&offset=[1-9]\d*$/.test(r))).toBe(true);
      // Each event once: of each kind, the page holds the start of the server's, in order.
      type Ev = { t_ns: number; kind: string; detail: string };
      const mine = await rv<Ev[]>('v.events().map((e) => ({ t_ns: e.t_ns, kind: e.kind, detail: e.detail }))');
      const all = (await op().call<Ev[]>('GET', `/api/sessions/${session.id}/events`)).json;
      expect(mine.length).toBeGreaterThan(held);
      for (let i = 1; i < mine.length; i++) expect(mine[i].t_ns).toBeGreaterThanOrEqual(mine[i - 1].t_ns);
      const ofKind = (evs: Ev[], kind: string) => evs.filter((e) => e.kind === kind).map((e) => [e.t_ns, e.detail]);
      for (const kind of new Set(mine.map((e) => e.kind))) {
        const got = ofKind(mine, kind);
        expect(ofKind(all, kind).slice(0, got.length)).toEqual(got);
      }
      // And as many of each kind as the summary counts (the page catches up at its next
      // refresh with what the session wrote since).
      const heldCounts = () => rv<Record<string, number>>('(() => { const m = {}; for (const e of v.events()) m[e.kind] = (m[e.kind] ?? 0) + 1; return m; })()');
      const counted = async () => {
        const s = await op().json<{ events: Record<string, number> }>(`/api/sessions/${session.id}/summary`);
        return Object.fromEntries(Object.entries(s.events).filter(([, n]) => n > 0));
      };
      let last = '';
      await waitFor('the events held per kind as the summary counts them', async () => {
        const [h, c] = [await heldCounts(), await counted()];
        last = `held ${JSON.stringify(h)}, summary ${JSON.stringify(c)}`;
        return JSON.stringify(Object.entries(h).sort()) === JSON.stringify(Object.entries(c).sort());
      }, 20_000, 250);
      console.log(`events per kind: ${last}`);
    } finally {
      await fresh.context.close();
    }
  });
});

describe('review page, switching sessions', () => {
  it('the plots of a session left are destroyed (uPlot keeps each one in its cursor-sync group)', async () => {
    const synced = () => page.evaluate('window.msmrReview.syncedPlots()') as Promise<number>;
    const open = async () => {
      await page.evaluate((id) => (window as unknown as { msmrReview: { go(r: unknown): void } }).msmrReview.go({ page: 'session', id }), session.id);
      await waitFor('the plots built', () => review<boolean>('!!v && !!v.plots() && v.plots().kinds().length > 0'), 15_000);
      return review<number>('v.plots().kinds().length');
    };
    const list = () => page.evaluate(() => (window as unknown as { msmrReview: { go(r: unknown): void } }).msmrReview.go({ page: 'sessions' }));
    let perSession = 0;
    for (let k = 0; k < 3; k++) {
      perSession = await open();
      await list();
    }
    console.log(`plots per session: ${perSession}; in the sync group after 3 sessions left: ${await synced()}`);
    expect(await synced()).toBe(0);
    expect(await open()).toBe(perSession);
    expect(await synced()).toBe(perSession);
    await list();
  });
});

/** A read of the synthetic session's events: its query (kinds as named, offset), and what
 * it was answered (events, bytes; status 200 unless the test made it fail). */
interface EventsAsk {
  query: string;
  kinds: string[];
  offset: number;
  events: number;
  bytes: number;
  status: number;
}

/** A page on a synthetic session, its answers served by the test; `asked` logs the paths
 * and queries asked, `bytes` the JSON served, `eventAsks` each read of the events. A test may
 * set `control.intercept`: called before an answer, it may hold it (until its promise ends)
 * or fail it (a status). */
async function openSynthetic(syn: Synthetic, openTimeoutMs = 20_000) {
  const c = await browser.newContext({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1 });
  const asked: string[] = [];
  const served = { bytes: 0 };
  const eventAsks: EventsAsk[] = [];
  const control: { intercept?: (u: URL) => Promise<number | undefined> } = {};
  const serve = async (route: Route) => {
    const u = new URL(route.request().url());
    const p = u.pathname;
    asked.push(p + u.search);
    const q = (k: string) => (u.searchParams.has(k) ? Number(u.searchParams.get(k)) : undefined);
    const fail = await control.intercept?.(u);
    const ask: EventsAsk | undefined = p.endsWith('/events')
      ? { query: u.search, kinds: (u.searchParams.get('kinds') ?? '').split(',').filter((k) => k), offset: q('offset') ?? 0, events: 0, bytes: 0, status: fail ?? 200 }
      : undefined;
    if (ask) eventAsks.push(ask);
    if (fail) return route.fulfill({ status: fail, contentType: 'application/json', body: JSON.stringify({ error: 'cannot read the session file' }) });
    let body: unknown;
    if (p.endsWith('/summary')) body = syn.summary;
    else if (p.endsWith('/events')) body = eventsAnswer(syn.events, u.searchParams);
    else if (p.endsWith('/track')) body = syn.track(q('from_ns'), q('to_ns'), q('max_points'));
    else return route.continue();
    const text = JSON.stringify(body);
    served.bytes += text.length;
    if (ask) {
      ask.events = (body as unknown[]).length;
      ask.bytes = text.length;
    }
    // (The page may have given the request up meanwhile.)
    await route.fulfill({ status: 200, contentType: 'application/json', body: text }).catch(() => undefined);
  };
  await c.route(`**/api/sessions/${syn.id}/**`, serve);
  const p = await c.newPage();
  p.on('pageerror', (e) => console.error('page error:', e.message));
  /** The requests that failed in the browser (path and query, and why): those the page gave up. */
  const failed: string[] = [];
  p.on('requestfailed', (r) => {
    const u = new URL(r.url());
    failed.push(`${u.pathname}${u.search} ${r.failure()?.errorText ?? ''}`);
  });
  await p.goto(`${host.base}/sessions/${syn.id}#token=${TOKENS.viewer}`);
  const rv = <T>(fn: string) => p.evaluate(`(() => { const v = window.msmrReview.view(); return ${fn}; })()`) as Promise<T>;
  await waitFor('the overview drawn', () => rv<boolean>('!!v && !!v.overview() && !!v.state() && v.path().firstChainAt !== undefined'), openTimeoutMs);
  return { c, p, rv, asked, served, eventAsks, control, failed };
}

describe('review page, an hour-long session', () => {
  let syn: Synthetic;
  beforeAll(() => {
    syn = syntheticSession(3600, 50);
  });

  it('draws from the decimated overview and fetches a zoomed window at full resolution', async () => {
    const t0 = Date.now();
    const { c, p, rv, asked, served } = await openSynthetic(syn);
    try {
      const shownMs = Date.now() - t0;
      const rows = await rv<number>('v.overview().t_ns.length');
      console.log(`hour-long session (${syn.rows} states): shown in ${shownMs} ms from opening the page; overview ${rows} rows, ${(served.bytes / 1e6).toFixed(2)} MB of JSON`);
      expect(rows).toBeLessThanOrEqual(2000);
      const trackAsks = asked.filter((a) => a.includes('/track'));
      expect(trackAsks).toHaveLength(1);
      expect(trackAsks[0]).toMatch(/max_points=2000/);
      // The spike of 0.2 rad survives the decimation (min/max buckets).
      const err = await rv<(number | null)[]>('v.plots().series("joint-0").error');
      expect(Math.max(...err.map((x) => x ?? 0))).toBeGreaterThan(0.2 * (180 / Math.PI) * 0.99);
      await p.screenshot({ path: screenshotPath('2x-06-hour-overview') });
      // Play at 64x for 2 s: frame times of the path view.
      await p.selectOption('#speed', '64');
      await p.locator('#play').click();
      await sleep(2000);
      await p.locator('#play').click();
      const frames = await rv<number[]>('Array.from({ length: v.path().frameTimes.length }, (_, i) => v.path().frameTimes.get(i)).slice(-100)');
      const sorted = [...frames].sort((a, b) => a - b);
      const t = await rv<number>('v.time()');
      const ahead = await rv<number>('v.aheadFetches()');
      console.log(`64x for 2 s: cursor at ${t.toFixed(1)} s; path frame p50 ${sorted[sorted.length >> 1]?.toFixed(2)} ms, max ${sorted.at(-1)?.toFixed(2)} ms; ${ahead} window(s) fetched ahead of the playhead`);
      expect(t).toBeGreaterThan(100);
      // Played, the stretch ahead was fetched at full resolution.
      expect(ahead).toBeGreaterThanOrEqual(1);
      const playAsks = asked.filter((a) => a.includes('/track') && a.includes('from_ns'));
      expect(playAsks.length).toBeGreaterThanOrEqual(1);
      for (const a of playAsks) expect(a).toMatch(/max_points=20000/);
      // At 1x from 20 min, the next seconds are at full resolution as they are played.
      await p.selectOption('#speed', '1');
      await rv('v.seek(1200)');
      await p.locator('#play').click();
      await waitFor('full resolution ahead at 1x', () =>
        rv<boolean>('!!v.cursorDetail() && !v.cursorDetail().decimated && v.cursorDetail().from_ns <= v.origin() + 1200e9 && v.cursorDetail().to_ns >= v.origin() + 1230e9'), 10_000);
      expect(await p.locator('#resolution').textContent()).toMatch(/full resolution/);
      await p.locator('#play').click();
      // Zoom into one minute: fetched at full resolution, spliced into the overview.
      const before = asked.length;
      const z0 = Date.now();
      await rv('v.zoom({ min: 600, max: 660 })');
      // (A window fetched while playing is there already: wait for this one.)
      await waitFor('the window at full resolution', () =>
        rv<boolean>('!!v.zoomDetail() && !v.busy() && v.zoomDetail().from_ns <= v.origin() + 600e9 + 1e6 && v.zoomDetail().to_ns >= v.origin() + 660e9 - 1e6'), 20_000);
      const zoomMs = Date.now() - z0;
      const q = asked.slice(before).find((a) => a.includes('/track'))!;
      const d = await rv<{ n: number; decimated: boolean; merged: number }>('({ n: v.zoomDetail().t_ns.length, decimated: v.zoomDetail().decimated, merged: v.merged().t_ns.length })');
      console.log(`zoom to 600-660 s: ${q}; ${d.n} rows, decimated ${d.decimated}, merged ${d.merged} rows, ${zoomMs} ms`);
      expect(q).toMatch(/from_ns=\d+&to_ns=\d+&max_points=20000/);
      expect(d.decimated).toBe(false);
      expect(d.n).toBeGreaterThan(2900);
      // Never the whole session at full resolution.
      expect(asked.filter((a) => a.includes('/track') && !a.includes('from_ns') && !a.includes('max_points=2000'))).toHaveLength(0);
      await rv('v.seek(630)');
      await waitFor('the zoomed window at full resolution', async () => /full resolution/.test((await p.locator('#resolution').textContent()) ?? ''), 5000);
      await p.locator('#review-plots').scrollIntoViewIfNeeded();
      await p.screenshot({ path: screenshotPath('2x-07-hour-zoomed'), fullPage: true });
      // A step from the window's last state goes to the next real state (1/50 s on), not to
      // the overview's next row, seconds away; and back from its first, the same.
      const settle = (what: string, from: number) =>
        waitFor(what, () => rv<boolean>(`!v.busy() && Math.abs(v.time() - ${from}) > 1e-6`), 10_000);
      for (const [edge, key, sign] of [['at(-1)', 'ArrowRight', 1], ['at(0)', 'ArrowLeft', -1]] as const) {
        await rv(`v.seek((v.zoomDetail().t_ns.${edge} - v.origin()) / 1e9)`);
        const t0 = await rv<number>('v.time()');
        await p.keyboard.press(key);
        await settle(`the step ${key} from the window's edge`, t0);
        const dt = ((await rv<number>('v.time()')) - t0) * sign;
        expect(dt).toBeGreaterThan(0.015);
        expect(dt).toBeLessThan(0.025);
      }
      // Two presses in a stretch only the overview covers: two states on, each real.
      // (On one of the overview's rows, a real state, about 2500 s in.)
      await rv('v.seek((v.overview().t_ns[Math.round(v.overview().t_ns.length * 2500 / 3600)] - v.origin()) / 1e9)');
      const t1 = await rv<number>('v.time()');
      await p.keyboard.press('ArrowRight');
      await p.keyboard.press('ArrowRight');
      await waitFor('both steps', async () => (await rv<number>('v.time()')) - t1 > 0.03 && !(await rv<boolean>('v.busy()')), 10_000);
      await sleep(300);
      const two = (await rv<number>('v.time()')) - t1;
      expect(two).toBeGreaterThan(0.035);
      expect(two).toBeLessThan(0.045);
    } finally {
      await c.close();
    }
  });

  it('a zoomed window stays at full resolution through a step and playback elsewhere', async () => {
    const { c, p, rv } = await openSynthetic(syn);
    /** Rows of the merged view between two session times, s. */
    const rowsIn = (a: number, b: number) =>
      rv<number>(`v.merged().t_ns.filter((t) => t >= v.origin() + ${a}e9 && t <= v.origin() + ${b}e9).length`);
    // 60 s at 50 Hz: 3001 states when at full resolution, about 33 rows of the overview.
    const zoomFull = async () => (await rowsIn(600, 660)) > 2900;
    const label = () => p.locator('#zoom-window').textContent({ timeout: 2000 });
    try {
      await rv('v.zoom({ min: 600, max: 660 })');
      await waitFor('the zoom at full resolution', async () => !(await rv<boolean>('v.busy()')) && (await zoomFull()), 20_000);
      // A step far outside the window fetches its own window around the cursor.
      await rv('v.seek((v.overview().t_ns[Math.round(v.overview().t_ns.length * 2500 / 3600)] - v.origin()) / 1e9)');
      const t1 = await rv<number>('v.time()');
      await p.keyboard.press('ArrowRight');
      await waitFor('the step', async () => !(await rv<boolean>('v.busy()')) && Math.abs((await rv<number>('v.time()')) - t1) > 1e-6, 10_000);
      expect(await rowsIn(2495, 2505)).toBeGreaterThan(400);
      console.log(`after a step at ${t1.toFixed(1)} s: ${await rowsIn(600, 660)} rows in the zoom's 600-660 s`);
      expect(await rowsIn(600, 660)).toBeGreaterThan(2900);
      expect(await label()).toBe('window 10:00.0–11:00.0 · full resolution');
      // Playback from 20 min fetches the stretch ahead of the playhead: the zoom's stays too.
      const ahead = await rv<number>('v.aheadFetches()');
      await rv('v.seek(1200)');
      await p.locator('#play').click();
      await waitFor('a window fetched ahead', async () => (await rv<number>('v.aheadFetches()')) > ahead && !(await rv<boolean>('v.busy()')), 10_000);
      await p.locator('#play').click();
      expect(await rowsIn(1200, 1230)).toBeGreaterThan(1400);
      expect(await rowsIn(600, 660)).toBeGreaterThan(2900);
      expect(await label()).toBe('window 10:00.0–11:00.0 · full resolution');
      // A window too long for one answer at full resolution says so.
      await rv('v.zoom({ min: 0, max: 1800 })');
      await waitFor('the long window', async () => /min\/max per bucket/.test((await label()) ?? ''), 10_000);
      await p.screenshot({ path: screenshotPath('2x-08-hour-zoom-kept') });
    } finally {
      await c.close();
    }
  });
});

describe('review page, a flood of events', () => {
  let syn: Synthetic;
  beforeAll(() => {
    // A fault flapping at 50 Hz for 50 minutes: a fault and a mode event every state, 300,000
    // events, with both marks (10:00, 40:00) and the e-stop (30:00) among them.
    syn = syntheticSession(3600, 50, 3, { fromS: 300, toS: 3300 });
  });

  /** How long each of the next `n` animation frames took, ms (requestAnimationFrame's times). */
  const frameIntervals = (p: Page, n: number) =>
    p.evaluate(
      (count) =>
        new Promise<number[]>((done) => {
          const out: number[] = [];
          let last = -1;
          const tick = (now: number) => {
            if (last >= 0) out.push(now - last);
            last = now;
            if (out.length < count) requestAnimationFrame(tick);
            else done(out);
          };
          requestAnimationFrame(tick);
        }),
      n,
    );
  const quantile = (xs: number[], q: number) => [...xs].sort((a, b) => a - b)[Math.min(xs.length - 1, Math.floor(xs.length * q))];

  it('opens without reading the flood: the marks and the e-stop listed, the flood counted; a kind switched on is read and listed; the plots and playback stay fast', async () => {
    const t0 = Date.now();
    const { c, p, rv, served, eventAsks, control } = await openSynthetic(syn, 60_000);
    try {
      const counts = syn.summary.events;
      const n = (kind: string) => counts[kind].toLocaleString('en-US');
      const keyEvents = syn.events.filter((e) => e.kind === 'mark' || e.kind === 'estop');
      await waitFor('the marks and the e-stop listed', async () => (await p.locator('#events li.event').count()) === keyEvents.length, 60_000);
      const openMs = Date.now() - t0;
      const rows = () => p.locator('#events li.event').count();
      // At open the events of the kinds listed at first were read, never the flood.
      const atOpen = [...eventAsks];
      const openEventBytes = atOpen.reduce((a, r) => a + r.bytes, 0);
      const floodBytes = JSON.stringify(syn.events).length;
      console.log(
        `flood of ${syn.events.length} events: opened in ${openMs} ms, ${(served.bytes / 1e6).toFixed(2)} MB of JSON served ` +
          `(events: ${atOpen.map((r) => `${r.query} -> ${r.events} events, ${r.bytes} B`).join('; ')}; all of them would be ${(floodBytes / 1e6).toFixed(1)} MB)`,
      );
      expect(atOpen.length).toBeGreaterThan(0);
      for (const r of atOpen) {
        expect(r.kinds.length).toBeGreaterThan(0);
        expect(r.kinds).not.toContain('fault');
        expect(r.kinds).not.toContain('mode');
      }
      expect(atOpen.flatMap((r) => r.kinds)).toEqual(expect.arrayContaining(['mark', 'estop']));
      expect(await rv<number>('v.events().length')).toBe(keyEvents.length);
      expect(openEventBytes).toBeLessThan(floodBytes / 1000);
      expect(served.bytes).toBeLessThan(floodBytes / 10);
      expect(openMs).toBeLessThan(30_000);
      // The flood is counted (from the summary), said not loaded, and draws no tick.
      expect(await p.locator('#events-hidden').textContent()).toBe(
        `${n('fault')} fault and ${n('mode')} mode events not loaded (switch a kind on to fetch it); every event is in the downloaded .mcap.`,
      );
      const fault = p.locator('#event-kinds button[data-kind="fault"]');
      const mode = p.locator('#event-kinds button[data-kind="mode"]');
      expect(await fault.textContent()).toBe(`fault ${n('fault')}`);
      expect(await fault.getAttribute('aria-pressed')).toBe('false');
      expect(await fault.getAttribute('class')).toMatch(/not-loaded/);
      expect(await rv<number>('v.plots().eventLinesDrawn')).toBeLessThanOrEqual(keyEvents.length);
      // Both marks and the e-stop are listed; a click on the mark at 40:00 seeks to it.
      expect(await p.locator('#events li[data-kind="mark"]').count()).toBe(2);
      expect(await p.locator('#events li[data-kind="estop"]').count()).toBe(1);
      const mark = await rv<number>(`v.events().findIndex((e) => e.kind === 'mark' && e.detail === 'pitting')`);
      const row = p.locator(`#events li[data-index="${mark}"]`);
      await row.locator('button').click();
      const want = (syn.events.find((e) => e.detail === 'pitting')!.t_ns - syn.startNs) / 1e9;
      expect(Math.abs((await rv<number>('v.time()')) - want)).toBeLessThan(1e-6);
      expect(await row.getAttribute('class')).toMatch(/current/);
      await p.screenshot({ path: screenshotPath('2x-09-event-flood'), fullPage: true });

      // The faults switched on, their read failing: the banner, the toggle off again.
      const banner = p.locator('[data-banner="events"]');
      control.intercept = async (u) => (u.pathname.endsWith('/events') ? 503 : undefined);
      // (Forced: a toggle that says it is disabled is one Playwright will not click.)
      await fault.click({ force: true });
      await banner.waitFor({ timeout: 10_000 });
      expect(await banner.textContent()).toMatch(/Cannot load the session's events: .*cannot read the session file/);
      await waitFor('the toggle no longer loading', async () => (await fault.getAttribute('aria-busy')) === 'false', 5000);
      expect(await fault.getAttribute('aria-pressed')).toBe('false');
      expect(await p.locator('#events li[data-kind="fault"]').count()).toBe(0);

      // Switched on again: read (kinds=fault only), the toggle says it is loading meanwhile.
      let release = () => {};
      const held = new Promise<void>((r) => (release = r));
      control.intercept = async (u) => {
        if (u.pathname.endsWith('/events')) await held;
        return undefined;
      };
      const before = eventAsks.length;
      const l0 = Date.now();
      // (Forced: a toggle that says it is disabled is one Playwright will not click.)
      await fault.click({ force: true });
      await waitFor('the toggle says it is loading', async () => ((await fault.textContent()) ?? '').includes('loading'), 5000);
      expect(await fault.getAttribute('aria-busy')).toBe('true');
      await p.screenshot({ path: screenshotPath('2x-09b-event-flood-loading') });
      release();
      await waitFor('the faults listed', async () => (await p.locator('#events li[data-kind="fault"]').count()) > 0, 30_000);
      const loadMs = Date.now() - l0;
      const reads = eventAsks.slice(before);
      console.log(`fault switched on: ${reads.map((r) => `${r.query} -> ${r.events} events, ${(r.bytes / 1e6).toFixed(1)} MB`).join('; ')}, listed in ${loadMs} ms`);
      expect(reads.map((r) => r.query)).toEqual(['?kinds=fault']);
      expect(reads[0].events).toBe(counts.fault);
      expect(await fault.getAttribute('aria-pressed')).toBe('true');
      expect(await banner.count()).toBe(0);
      expect(await p.locator('#events-hidden').textContent()).toMatch(new RegExp(`^${n('mode')} mode events not loaded .*\\.mcap\\.$`));
      // Every fault is reachable: listed, the rows stay few; scrolled to the end, the last one.
      await p.locator('#events-scroll').evaluate((box) => (box.scrollTop = box.scrollHeight));
      const lastFault = await rv<number>(`v.events().map((e) => e.kind).lastIndexOf('fault')`);
      const last = await rv<SessionEvent>(`v.events()[${lastFault}]`);
      const synLast = syn.events.filter((e) => e.kind === 'fault').at(-1)!;
      expect([last.t_ns, last.detail]).toEqual([synLast.t_ns, synLast.detail]);
      await p.locator(`#events li[data-index="${lastFault}"]`).waitFor({ timeout: 5000 });
      expect(await rows()).toBeLessThanOrEqual(200);
      await p.screenshot({ path: screenshotPath('2x-10-event-flood-faults') });
      // Off and on again: nothing read again.
      // (Forced: a toggle that says it is disabled is one Playwright will not click.)
      await fault.click({ force: true });
      await waitFor('the faults hidden', async () => (await fault.getAttribute('aria-pressed')) === 'false', 5000);
      // (Forced: a toggle that says it is disabled is one Playwright will not click.)
      await fault.click({ force: true });
      await waitFor('the faults listed again', async () => (await fault.getAttribute('aria-pressed')) === 'true', 5000);
      expect(eventAsks.length).toBe(before + 1);

      // The mode changes too: then the page holds every event, each kind as the server sends it.
      await mode.click();
      await waitFor('every event read', () => rv<boolean>(`v.events().length === ${syn.events.length}`), 60_000);
      const mine = await rv<SessionEvent[]>('v.events()');
      for (const kind of Object.keys(counts))
        expect(mine.filter((e) => e.kind === kind).map((e) => [e.t_ns, e.detail])).toEqual(syn.events.filter((e) => e.kind === kind).map((e) => [e.t_ns, e.detail]));
      for (let i = 1; i < mine.length; i++) expect(mine[i].t_ns).toBeGreaterThanOrEqual(mine[i - 1].t_ns);
      expect(await p.locator('#events-hidden').textContent()).toBe('');

      // With all 300,000: the work of a frame at a cursor moved (the replay, the plots' cursor,
      // the event shown).
      const seekMs = await rv<number>('(() => { const t0 = performance.now(); for (let k = 0; k < 20; k++) v.seek(1000 + k * 7.3); return (performance.now() - t0) / 20; })()');
      // Playing at 64x fetches the stretch ahead of the playhead, which draws the plots again.
      await rv('v.seek(1000)');
      await p.selectOption('#speed', '64');
      await p.locator('#play').click();
      const frames = await frameIntervals(p, 120);
      await p.locator('#play').click();
      const lines = await rv<number | undefined>('v.plots().eventLinesDrawn');
      console.log(
        `every event read (${(served.bytes / 1e6).toFixed(1)} MB of JSON served in all): ${await rows()} event rows in the DOM; ` +
          `a seek's frame ${seekMs.toFixed(2)} ms; 64x playback frames p50 ${quantile(frames, 0.5).toFixed(1)} ms, p90 ${quantile(frames, 0.9).toFixed(1)} ms, max ${Math.max(...frames).toFixed(1)} ms; ` +
          `${lines} event lines in a plot's last draw`,
      );
      expect(await rows()).toBeLessThanOrEqual(200);
      expect(lines).toBeLessThanOrEqual(4000);
      expect(seekMs).toBeLessThan(50);
      // Loose: a frame is 17 ms; the window fetched ahead makes one of a few hundred.
      expect(quantile(frames, 0.9)).toBeLessThan(200);
    } finally {
      await c.close();
    }
  }, 120_000);

  it('a kind of more events than a browser should hold is never read: its toggle says so and asks for nothing', async () => {
    // The summary of a day-long flood (the events served stay the hour's: only the figures count).
    const day: Synthetic = { ...syn, summary: { ...syn.summary, events: { ...syn.summary.events, fault: 4_320_000 } } };
    const { c, p, rv, eventAsks } = await openSynthetic(day, 60_000);
    try {
      await waitFor('the marks listed', async () => (await p.locator('#events li[data-kind="mark"]').count()) === 2, 30_000);
      const fault = p.locator('#event-kinds button[data-kind="fault"]');
      expect(await fault.getAttribute('aria-disabled')).toBe('true');
      expect(await fault.getAttribute('class')).toMatch(/too-many/);
      expect(await fault.getAttribute('title')).toMatch(/4,320,000 fault events: too many to load in the browser/);
      expect(await p.locator('#events-hidden').textContent()).toMatch(/4,320,000 fault events too many to load here \(open the \.mcap in Foxglove/);
      const before = eventAsks.length;
      // (Forced: a toggle that says it is disabled is one Playwright will not click.)
      await fault.click({ force: true });
      // The mode toggle (150,001: readable) still reads its kind: after it, nothing was asked for the faults.
      await p.locator('#event-kinds button[data-kind="mode"]').click();
      await waitFor('the modes read', () => rv<boolean>(`v.loadedKinds().includes('mode')`), 30_000);
      const asked = eventAsks.slice(before).flatMap((r) => r.kinds);
      expect(asked).toEqual(['mode']);
      expect(await rv<string[]>('v.loadedKinds()')).not.toContain('fault');
      await p.screenshot({ path: screenshotPath('2x-11-event-flood-too-many') });
    } finally {
      await c.close();
    }
  }, 120_000);

  it('a kind too many to read whole is read within a zoomed window of at most 10 min: another window reads it again, zoomed out it is dropped', async () => {
    // The same day-long summary: 4,320,000 faults counted, the hour's 150,000 served.
    const day: Synthetic = { ...syn, summary: { ...syn.summary, events: { ...syn.summary.events, fault: 4_320_000 } } };
    const { c, p, rv, asked, eventAsks, control, failed } = await openSynthetic(day, 60_000);
    try {
      await waitFor('the marks listed', async () => (await p.locator('#events li[data-kind="mark"]').count()) === 2, 30_000);
      expect(await rv<boolean>('v.recording()')).toBe(false);
      const fault = p.locator('#event-kinds button[data-kind="fault"]');
      const line = () => p.locator('#events-hidden').textContent();
      const total = day.summary.events.fault.toLocaleString('en-US');
      const origin = await rv<number>('v.origin()');
      const keyCount = day.events.filter((e) => e.kind === 'mark' || e.kind === 'estop').length;
      /** A zoom's window in log time, rounded outward, and the synthetic session's faults in it. */
      const windowOf = (a: number, b: number) => ({ a, b, from: Math.floor(origin + a * 1e9), to: Math.ceil(origin + b * 1e9) });
      type W = ReturnType<typeof windowOf>;
      const faultsIn = (w: W) => day.events.filter((e) => e.kind === 'fault' && e.t_ns >= w.from && e.t_ns <= w.to);
      const queryOf = (w: W) => `?kinds=fault&from_ns=${BigInt(w.from)}&to_ns=${BigInt(w.to)}`;
      const heldFaults = () => rv<[number, string][]>(`v.events().filter((e) => e.kind === 'fault').map((e) => [e.t_ns, e.detail])`);
      /** The events listed: the rows in the DOM and those the list's padding stands for. */
      const listed = () =>
        p.evaluate((rowPx) => {
          const ul = document.getElementById('events')!;
          const pad = (parseFloat(ul.style.paddingTop) || 0) + (parseFloat(ul.style.paddingBottom) || 0);
          return Math.round(pad / rowPx) + ul.querySelectorAll('li.event').length;
        }, EVENT_ROW_PX);
      /** The faults of `w` held, listed and counted on the toggle and the line. */
      const expectWindowShown = async (w: W) => {
        const want = faultsIn(w);
        await waitFor(`the faults of ${w.a}-${w.b} s held`, async () => (await heldFaults()).length === want.length && (await fault.getAttribute('aria-busy')) === 'false', 30_000);
        expect(await heldFaults()).toEqual(want.map((e) => [e.t_ns, e.detail]));
        expect(await listed()).toBe(want.length + keyCount);
        const n = want.length.toLocaleString('en-US');
        expect(await fault.textContent()).toBe(`fault ${total} · ${n} in view`);
        expect(await fault.getAttribute('aria-pressed')).toBe('true');
        expect(await fault.getAttribute('class')).toMatch(/windowed/);
        expect(await line()).toContain(`fault: the ${n} events of ${formatClock(w.a)}–${formatClock(w.b)} listed (of ${total})`);
        // The fault rows in the DOM are of the window.
        const rows = await p.locator('#events li[data-kind="fault"]').evaluateAll((lis) => lis.map((li) => Number((li as HTMLElement).dataset.index)));
        expect(rows.length).toBeGreaterThan(0);
        const times = await rv<number[]>(`[${rows.join(',')}].map((i) => v.events()[i].t_ns)`);
        for (const t of times) expect(t >= w.from && t <= w.to).toBe(true);
        return want.length;
      };

      // Zoomed into half an hour: still too many.
      await rv('v.zoom({ min: 0, max: 1800 })');
      expect(await fault.getAttribute('aria-disabled')).toBe('true');
      expect(await fault.getAttribute('class')).toMatch(/too-many/);

      // Into a minute (10:00-11:00): the toggle reads the window's.
      const a = windowOf(600, 660);
      await rv(`v.zoom({ min: ${a.a}, max: ${a.b} })`);
      await waitFor('the toggle clickable', async () => (await fault.getAttribute('aria-disabled')) === 'false', 5000);
      expect(await fault.getAttribute('class')).not.toMatch(/too-many/);
      expect(await fault.getAttribute('title')).toMatch(/fetch and list the fault events of the window shown, 10:00\.0–11:00\.0/);
      expect(await line()).toMatch(/4,320,000 fault events too many to load here \(switch one on for those of 10:00\.0–11:00\.0/);
      const before = eventAsks.length;
      const t0 = Date.now();
      await fault.click();
      const nA = await expectWindowShown(a);
      const readMs = Date.now() - t0;
      expect(eventAsks.slice(before).map((r) => r.query)).toEqual([queryOf(a)]);
      // 3,000 faults in a minute would paint the plots over: they are ticks, and only the
      // mark at 10:00 is a line over the plot.
      await waitFor('the plots drawn with the faults', async () => (await rv<number>('v.plots().eventLinesDrawn')) > 100, 5000);
      expect(await rv<number>('v.plots().eventLinesFull')).toBeLessThanOrEqual(1);
      await p.screenshot({ path: screenshotPath('2x-12-event-flood-window'), fullPage: true });

      // Two zooms in a row, the first window's read held until the second was asked for:
      // the old faults dropped at once, the first read given up (its download stopped), the
      // last window's kept.
      const b = windowOf(1200, 1500);
      const last = windowOf(2000, 2100);
      let release = () => {};
      const held = new Promise<void>((r) => (release = r));
      control.intercept = async (u) => {
        if (u.pathname.endsWith('/events')) await held;
        return undefined;
      };
      const before2 = eventAsks.length;
      await rv(`v.zoom({ min: ${b.a}, max: ${b.b} })`);
      expect(await heldFaults()).toEqual([]);
      await waitFor('the toggle says it is loading', async () => ((await fault.textContent()) ?? '').includes('loading'), 5000);
      // (Logged as asked before its answer is held; eventAsks once it is answered.)
      await waitFor('the first window asked for', async () => asked.some((q) => q.endsWith(`/events${queryOf(b)}`)), 5000);
      await rv(`v.zoom({ min: ${last.a}, max: ${last.b} })`);
      expect(await heldFaults()).toEqual([]);
      await waitFor('the first window given up', async () => failed.some((f) => f.startsWith(`/api/sessions/${day.id}/events${queryOf(b)} `)), 5000);
      expect(failed.find((f) => f.includes(queryOf(b)))).toMatch(/ERR_ABORTED/);
      release();
      control.intercept = undefined;
      const nLast = await expectWindowShown(last);
      expect(eventAsks.slice(before2).map((r) => r.query)).toEqual([queryOf(b), queryOf(last)]);
      // Only the first read was given up.
      expect(failed.filter((f) => f.includes('/events'))).toHaveLength(1);
      await p.screenshot({ path: screenshotPath('2x-13-event-flood-window-moved') });

      // Zoomed out: the faults dropped, the toggle disabled again, the line as before.
      const before3 = eventAsks.length;
      await rv('v.zoom(null)');
      expect(await heldFaults()).toEqual([]);
      await waitFor('the toggle disabled', async () => (await fault.getAttribute('aria-disabled')) === 'true', 5000);
      expect(await fault.getAttribute('class')).toMatch(/too-many/);
      expect(await fault.getAttribute('aria-pressed')).toBe('false');
      expect(await fault.textContent()).toBe(`fault ${total}`);
      expect(await line()).toMatch(/4,320,000 fault events too many to load here \(open the \.mcap in Foxglove/);
      expect(await listed()).toBe(keyCount);
      // Zoomed in again, the kind stays off until switched on: nothing is read.
      await rv(`v.zoom({ min: ${a.a}, max: ${a.b} })`);
      await waitFor('the toggle clickable again', async () => (await fault.getAttribute('aria-disabled')) === 'false', 5000);
      expect(await fault.getAttribute('aria-pressed')).toBe('false');
      expect(eventAsks.length).toBe(before3);

      // A window's read failing: the banner, the toggle off again, nothing held.
      const banner = p.locator('[data-banner="events"]');
      control.intercept = async (u) => (u.pathname.endsWith('/events') ? 503 : undefined);
      await fault.click();
      await banner.waitFor({ timeout: 10_000 });
      expect(await banner.textContent()).toMatch(/Cannot load the session's events: .*cannot read the session file/);
      await waitFor('the toggle no longer loading', async () => (await fault.getAttribute('aria-busy')) === 'false', 5000);
      expect(await fault.getAttribute('aria-pressed')).toBe('false');
      expect(await heldFaults()).toEqual([]);
      expect(eventAsks.slice(before3).map((r) => [r.query, r.status])).toEqual([[queryOf(a), 503]]);
      // Switched on again, it reads; switched off, the faults are dropped.
      control.intercept = undefined;
      await fault.click();
      await expectWindowShown(a);
      expect(await banner.count()).toBe(0);
      await fault.click();
      await waitFor('the faults dropped', async () => (await heldFaults()).length === 0, 5000);
      expect(await fault.getAttribute('aria-pressed')).toBe('false');
      expect(await fault.getAttribute('aria-disabled')).toBe('false');
      expect(await rv<string[]>('v.loadedKinds()')).not.toContain('fault');
      console.log(
        `fault within a window: ${queryOf(a)} -> ${nA} faults listed in ${readMs} ms; two zooms in a row asked ${[b, last].map(queryOf).join(' then ')}, ` +
          `${nLast} faults of ${formatClock(last.a)}–${formatClock(last.b)} kept; event reads in all: ${eventAsks.map((r) => `${r.query || '(all)'} ${r.status}`).join('; ')}`,
      );
    } finally {
      await c.close();
    }
  }, 120_000);

  it('a read under way when its session is left is given up: its download stops, no banner', async () => {
    const { c, p, asked, control, failed } = await openSynthetic(syn, 60_000);
    try {
      await waitFor('the marks listed', async () => (await p.locator('#events li[data-kind="mark"]').count()) > 0, 30_000);
      let release = () => {};
      const held = new Promise<void>((r) => (release = r));
      control.intercept = async (u) => {
        if (u.pathname.endsWith('/events')) await held;
        return undefined;
      };
      await p.locator('#event-kinds button[data-kind="fault"]').click();
      await waitFor('the faults asked for', async () => asked.some((q) => q.includes('/events?kinds=fault')), 5000);
      expect(failed).toEqual([]);
      await p.evaluate(() => (window as unknown as { msmrReview: { go(r: unknown): void } }).msmrReview.go({ page: 'sessions' }));
      await waitFor('the read given up', async () => failed.some((f) => f.includes('/events?kinds=fault') && f.includes('ERR_ABORTED')), 5000);
      release();
      await p.locator('section.sessions table.session-table').waitFor({ timeout: 10_000 });
      expect(await p.locator('[data-banner="events"]').count()).toBe(0);
      expect(failed).toHaveLength(1);
    } finally {
      control.intercept = undefined;
      await c.close();
    }
  }, 60_000);
});
