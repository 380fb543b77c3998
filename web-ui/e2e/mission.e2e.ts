// Missions and the recorder's health in a real browser, against a real msmr-server with one
// simulated robot whose session files split every few seconds (so a mission has parts): the
// live page starts a mission (its name shown, its file in GET /api/sessions), the review list
// shows the mission and filters by it, a session's view links its parts and follows a part
// still recording without a reload, End mission ends it, a viewer sees it read-only; and a
// data directory removed under the server brings up the "recording FAILING" banner while the
// robot still drives, gone once the directory is back.
import { afterAll, beforeAll, describe, expect, it } from 'vitest';
import type { Browser, BrowserContext, Page } from 'playwright-core';
import { mkdirSync, rmSync } from 'node:fs';
import { api, launchBrowser, pageHost, screenshotPath, startServer, TOKENS, waitFor, type PageHost, type Server } from './harness';
import type { SessionInfo } from '../src/types';

const ROBOT = 'sim-1';
const NAME = 'Hull port side e2e';
/** The server splits session files after this many seconds. */
const SPLIT_S = 6;

let server: Server;
let host: PageHost;
let browser: Browser;
let live: { context: BrowserContext; page: Page };
/** The first file of the mission. */
let firstPart: SessionInfo;

const op = () => api(server);
const sessions = () => op().json<SessionInfo[]>('/api/sessions');
const openFile = async () => (await sessions()).find((s) => s.robot === ROBOT && s.end_ns === null);
const text = async (p: Page, sel: string) => ((await p.locator(sel).textContent()) ?? '').trim();

async function openPage(token: string, path: string): Promise<{ context: BrowserContext; page: Page }> {
  const context = await browser.newContext({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1, acceptDownloads: true });
  await context.addInitScript(() => {
    const csp: string[] = [];
    (window as unknown as { __csp: string[] }).__csp = csp;
    document.addEventListener('securitypolicyviolation', (e) => csp.push(`${e.violatedDirective} ${e.blockedURI}`));
  });
  const page = await context.newPage();
  page.on('pageerror', (e) => console.error('page error:', e.message));
  await page.goto(`${host.base}${path}#token=${encodeURIComponent(token)}`);
  return { context, page };
}

beforeAll(async () => {
  server = await startServer(1, '127.0.0.1:0', ['[recorder]', `split_duration_s = ${SPLIT_S}`]);
  host = await pageHost(server);
  console.log(`page served by ${host.mode} at ${host.base}; server ${server.origin}${host.why ? ` (${host.why})` : ''}`);
  browser = await launchBrowser();
  await waitFor('the robot recorded', async () => !!(await openFile()), 20_000, 200);
  live = await openPage(TOKENS.operator, '/');
  await live.page.locator(`.fleet-item[data-robot="${ROBOT}"]`).waitFor({ timeout: 20_000 });
});

afterAll(async () => {
  await live?.context.close();
  await browser?.close();
  await host?.stop();
  await server?.stop();
});

describe('missions', () => {
  it('the live page starts a mission by name and shows it; the session list agrees', async () => {
    const page = live.page;
    await waitFor('the Mission control to say none runs', async () => (await text(page, '#mission-now')) === 'no mission', 10_000, 100);
    // No name, no start; End has nothing to end.
    expect(await page.locator('#mission-start').isDisabled()).toBe(true);
    expect(await page.locator('#mission-end').isDisabled()).toBe(true);
    expect(await page.locator('#mission-name').getAttribute('maxlength')).toBe('80');
    await page.fill('#mission-name', NAME);
    expect(await page.locator('#mission-start').isDisabled()).toBe(false);
    // Enter in the field starts it (the form's submit), as the button does.
    await page.locator('#mission-name').press('Enter');
    await waitFor('the mission shown', async () => (await text(page, '#mission-now')).startsWith(`“${NAME}”`), 5000, 50);
    expect(await text(page, '#mission-msg')).toMatch(new RegExp(`Mission “${NAME}” started: recording into ${ROBOT}-`));
    const file = await waitFor('the mission file in the list', async () => {
      const f = await openFile();
      return f?.mission === NAME ? f : undefined;
    }, 5000, 100);
    expect(file.part).toBe(1);
    expect(file.previous).toBeNull();
    firstPart = file;
    // The field is emptied and gives the keys back to driving.
    expect(await page.inputValue('#mission-name')).toBe('');
    expect(await page.evaluate(() => document.activeElement?.id ?? '')).not.toBe('mission-name');
    expect(await page.locator('#mission-end').isDisabled()).toBe(false);
    await page.locator('#mission-panel').scrollIntoViewIfNeeded();
    await page.screenshot({ path: screenshotPath('m1-live-mission') });
  });

  it('the review list shows the mission and its parts, and filters by it', async () => {
    // The recorder splits the mission's file: part 2 continues part 1.
    const second = await waitFor('part 2 of the mission', async () => (await sessions()).find((s) => s.previous === firstPart.id), (SPLIT_S + 8) * 1000, 200);
    expect(second.mission).toBe(NAME);
    expect(second.part).toBe(2);
    const { context, page } = await openPage(TOKENS.viewer, '/sessions');
    try {
      const row = (id: string) => page.locator(`tr[data-session="${id}"]`);
      await row(second.id).waitFor({ timeout: 10_000 });
      const headers = await page.locator('.session-table th').allTextContents();
      expect(headers.slice(0, 3)).toEqual(['Robot', 'Mission', 'Start']);
      expect(await row(firstPart.id).locator('td').nth(1).textContent()).toBe(NAME);
      expect(await row(second.id).locator('td').nth(1).textContent()).toBe(`${NAME} · part 2`);
      const plain = (await sessions()).find((s) => s.robot === ROBOT && !s.mission)!;
      expect(plain).toBeTruthy();
      expect(await row(plain.id).locator('td').nth(1).textContent()).toBe('—');
      // The filter: text the mission's name contains, any case.
      await page.fill('#filter-mission', 'PORT side');
      await waitFor('the filter applied', async () => (await row(plain.id).count()) === 0, 3000, 50);
      const shown = await page.locator('#session-rows tr[data-session] td:nth-child(2)').allTextContents();
      console.log(`mission filter 'PORT side': ${shown.length} rows: ${shown.join(' | ')}`);
      expect(shown.length).toBeGreaterThanOrEqual(2);
      for (const m of shown) expect(m).toContain(NAME);
      await page.fill('#filter-mission', 'no such mission');
      await waitFor('no row', async () => /No session matches/.test(await text(page, '#session-rows')), 3000, 50);
      await page.fill('#filter-mission', '');
      await row(plain.id).waitFor({ timeout: 3000 });
      await page.screenshot({ path: screenshotPath('m2-review-list-missions') });

      // A part's view: its mission, and a link to the next part; the next one links back.
      await row(firstPart.id).locator('a').click();
      await waitFor('the mission line', async () => (await text(page, '#session-mission')).includes(NAME), 10_000, 50);
      expect(await page.locator('#part-previous').count()).toBe(0);
      expect(await page.locator('#part-next').getAttribute('href')).toBe(`/sessions/${encodeURIComponent(second.id)}`);
      await page.locator('#part-next').click();
      await waitFor('part 2 shown', async () => new URL(page.url()).pathname === `/sessions/${encodeURIComponent(second.id)}`, 5000, 50);
      await waitFor('its mission line', async () => /part 2/.test(await text(page, '#session-mission')), 10_000, 50);
      expect(await page.locator('#part-previous').getAttribute('title')).toBe(firstPart.id);
      await page.screenshot({ path: screenshotPath('m3-session-parts') });
      // A part still recording is followed without a reload: its end grows, and once the
      // recorder moves on to part 3 the link to it appears.
      const view = <T>(fn: string) => page.evaluate(`(() => { const v = window.msmrReview.view(); return ${fn}; })()`) as Promise<T>;
      if (await view<boolean>('v.recording()')) {
        const end0 = await view<number>('v.end()');
        await waitFor('the recording part read again', async () => (await view<number>('v.end()')) > end0 + 1, 12_000, 200);
        console.log(`part 2 recording: its end went from ${end0.toFixed(1)} s to ${(await view<number>('v.end()')).toFixed(1)} s without a reload`);
      }
      await waitFor('the link to part 3', async () => (await page.locator('#part-next').count()) > 0, (SPLIT_S + 12) * 1000, 200);
      const third = (await sessions()).find((s) => s.previous === second.id)!;
      expect(await page.locator('#part-next').getAttribute('title')).toBe(third.id);
      expect(await view<boolean>('v.recording()')).toBe(false);
      expect(await page.evaluate('window.__csp')).toEqual([]);
    } finally {
      await context.close();
    }
  });

  it('a viewer sees the mission but cannot start or end one', async () => {
    const { context, page } = await openPage(TOKENS.viewer, '/');
    try {
      await waitFor('the mission shown to the viewer', async () => (await text(page, '#mission-now')).startsWith(`“${NAME}”`), 10_000, 100);
      expect(await page.locator('#mission-name').isDisabled()).toBe(true);
      expect(await page.locator('#mission-start').isDisabled()).toBe(true);
      expect(await page.locator('#mission-end').isDisabled()).toBe(true);
      expect(await page.locator('#mission-start').getAttribute('title')).toMatch(/operator token/);
    } finally {
      await context.close();
    }
  });

  it('End mission ends it; the robot goes on recording outside a mission', async () => {
    const page = live.page;
    await page.locator('#mission-end').click();
    await waitFor('no mission shown', async () => (await text(page, '#mission-now')) === 'no mission', 5000, 50);
    expect(await text(page, '#mission-msg')).toMatch(new RegExp(`Mission “${NAME}” ended`));
    const f = await waitFor('a plain file recording', async () => {
      const o = await openFile();
      return o && o.mission === null ? o : undefined;
    }, 5000, 100);
    expect(f.mission).toBeNull();
    expect(await page.locator('#mission-end').isDisabled()).toBe(true);
    // Ending again is refused by the server with its own words (the button is disabled, so
    // through the API).
    const again = await op().call<{ error: string }>('DELETE', `/api/robots/${ROBOT}/mission`);
    expect(again.status).toBe(409);
  });
});

describe('the recorder failing', () => {
  it('a vanished data directory brings up the banner, driving goes on; back, the banner goes', async () => {
    const page = live.page;
    const hook = <T>(fn: string) => page.evaluate(`(() => { const m = window.msmr; return ${fn}; })()`) as Promise<T>;
    expect(await page.locator('[data-banner="recorder"]').count()).toBe(0);
    rmSync(server.dataDir, { recursive: true, force: true });
    try {
      // A mission start with the directory gone: refused with the server's reason, and the
      // recorder is failing at once.
      await page.fill('#mission-name', 'tank e2e');
      await page.locator('#mission-start').click();
      await waitFor('the refusal', async () => /Recording problem: .*still be driven/.test(await text(page, '#mission-msg')), 5000, 50);
      const banner = page.locator('[data-banner="recorder"]');
      await banner.waitFor({ timeout: 6000 });
      const said = await banner.textContent();
      console.log(`recorder banner: ${said}`);
      expect(said).toMatch(/recording FAILING .*driving is not affected/);
      expect(await banner.getAttribute('class')).toMatch(/warn/);
      // Driving is not blocked: the keys drive the robot.
      await page.locator('#pathview').click({ position: { x: 400, y: 300 } });
      await waitFor('ready to drive', () => hook<boolean>('m.teleopOpen() && !m.drive.blocked'), 15_000);
      // The page says the mission is kept until it can be recorded.
      expect(await text(page, '#mission-now')).toMatch(/^“tank e2e” \(kept/);
      await page.keyboard.down('ArrowUp');
      try {
        await waitFor('the robot moving while the recorder fails', async () => (await op().json<{ modules: { v: number }[] }>(`/api/robots/${ROBOT}/state`)).modules[0].v > 0.01, 5000, 50);
        await page.screenshot({ path: screenshotPath('m4-recorder-failing') });
      } finally {
        await page.keyboard.up('ArrowUp');
      }
    } finally {
      mkdirSync(server.dataDir, { recursive: true });
    }
    await waitFor('the banner gone once the directory is back', async () => (await page.locator('[data-banner="recorder"]').count()) === 0, 20_000, 200);
    const stats = await op().json<{ recorder: { status: string } }>('/api/stats');
    expect(stats.recorder.status).toBe('ok');
    // The mission was kept: its file opens once the directory takes files again.
    await waitFor('the kept mission recording', async () => /^“tank e2e”( \(part \d+\))?$/.test(await text(page, '#mission-now')), 10_000, 100);
    expect((await sessions()).find((f) => f.robot === ROBOT && f.end_ns === null)?.mission).toBe('tank e2e');
    await page.locator('#mission-end').click();
    await waitFor('no mission shown', async () => (await text(page, '#mission-now')) === 'no mission', 5000, 50);
    await waitFor('the robot still', async () => Math.abs((await op().json<{ modules: { v: number }[] }>(`/api/robots/${ROBOT}/state`)).modules[0].v) < 0.002, 8000, 100);
    expect(await page.evaluate('window.__csp')).toEqual([]);
  });
});
