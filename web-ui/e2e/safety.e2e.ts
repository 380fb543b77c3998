// The live page's safety rules that need a real browser, against a real msmr-server with two
// simulated robots (sim-1, sim-2), each result checked through the HTTP API: a dialog opening
// while a key is held stops the robot; Space on a focused select is an e-stop; the release and
// mark dialogs act on the robot they were opened for and close when another robot is picked;
// a hung robot list is asked one request at a time; a robot without RobotInfo shows neither the
// previous robot's gains nor its joint limits and takes no stale gains; a robot two agents
// claim shows the server's `problem`; a robot whose states stop coming shows NO TELEMETRY in
// the fleet list; an error frame repeated at the frame rate sets its banner once; teleop
// handshakes the server keeps refusing are said in a banner; a review chunk that fails to load says so. Request routing (page.route,
// page.routeWebSocket) stands in for a slow server, a missing RobotInfo, a second agent, a
// stalled telemetry link, a stream of refusals and a failed chunk, which the demo server cannot
// make.
import { afterAll, afterEach, beforeAll, describe, expect, it } from 'vitest';
import type { Browser, BrowserContext, Page, Request, Route } from 'playwright-core';
import { api, holdsFor, launchBrowser, pageHost, screenshotPath, startServer, TOKENS, waitFor, type PageHost, type Server } from './harness';

const A = 'sim-1';
const B = 'sim-2';

interface StateLite {
  mode: string;
  modules: { v: number }[];
  cmd: { v: number; omega: number };
}

let server: Server;
let host: PageHost;
let browser: Browser;
let page: Page;

const op = () => api(server);
const state = (id = A) => op().json<StateLite>(`/api/robots/${id}/state`);
const speed = async (id = A) => (await state(id)).modules[0].v;
const estopped = async (id: string) => (await state(id)).mode === 'estop';
const sleep = (ms: number) => new Promise((r) => setTimeout(r, ms));
const hook = <T>(fn: string) => page.evaluate(`(() => { const m = window.msmr; return ${fn}; })()`) as Promise<T>;
const text = async (p: Page, sel: string) => ((await p.locator(sel).textContent()) ?? '').trim();

async function openPage(): Promise<{ context: BrowserContext; page: Page }> {
  const context = await browser.newContext({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1 });
  const p = await context.newPage();
  p.on('pageerror', (e) => console.error('page error:', e.message));
  return { context, page: p };
}

async function goLive(p: Page): Promise<void> {
  await p.goto(`${host.base}/#token=${encodeURIComponent(TOKENS.operator)}`);
  await p.locator(`.fleet-item[data-robot="${A}"]`).waitFor({ timeout: 20_000 });
  await p.locator(`.fleet-item[data-robot="${B}"]`).waitFor({ timeout: 20_000 });
}

async function pick(p: Page, id: string): Promise<void> {
  await p.locator(`.fleet-item[data-robot="${id}"]`).click();
  await waitFor(`${id} picked`, async () => (await text(p, '#robot-name')) === id, 3000);
}

/** Releases a robot's e-stop over the API and arms this page again if it shows that robot. */
async function releaseAndArm(id: string): Promise<void> {
  if (await estopped(id)) expect((await op().call('POST', `/api/robots/${id}/estop/release`)).status).toBe(200);
  await waitFor(`${id} released`, async () => !(await estopped(id)), 3000);
  if ((await text(page, '#robot-name')) !== id) return;
  await waitFor('the ARM button', () => page.locator('#arm').isVisible(), 3000);
  await page.locator('#arm').click();
}

/** Arms the page for the robot picked if it needs it: presses ARM until the page says it is
 * armed (the button on screen may still be the previous robot's for one render). */
async function armIfShown(): Promise<void> {
  await waitFor('the page armed', async () => {
    if (!(await hook<boolean>('m.needsArm()'))) return true;
    await page.locator('#arm').click({ timeout: 500 }).catch(() => undefined);
    return false;
  }, 5000);
}

async function ready(): Promise<void> {
  await waitFor('the page to be ready to drive', () => hook<boolean>('m.teleopOpen() && !m.drive.blocked'), 15_000);
}

beforeAll(async () => {
  server = await startServer(2);
  host = await pageHost(server);
  console.log(`page served by ${host.mode} at ${host.base}; server ${server.origin}${host.why ? ` (${host.why})` : ''}`);
  browser = await launchBrowser();
  await waitFor('both robots online', async () => {
    const r = await op().json<{ id: string; online: boolean }[]>('/api/robots');
    return [A, B].every((id) => r.some((x) => x.id === id && x.online));
  }, 20_000);
  ({ page } = await openPage());
  await goLive(page);
});

afterEach(async () => {
  await page.keyboard.up('ArrowUp').catch(() => {});
  // A failed test leaves no dialog open for the next.
  await page.evaluate(() => {
    for (const id of ['mark-dialog', 'release-dialog']) {
      const d = document.getElementById(id) as HTMLDialogElement;
      if (d.open) d.close('cancel');
    }
  });
});

afterAll(async () => {
  await browser?.close();
  await host?.stop();
  await server?.stop();
});

describe('keys and dialogs', () => {
  it('M while a key is held: the mark dialog opens and the robot stops, and stays still while the note is typed', async () => {
    await pick(page, A);
    await ready();
    await page.locator('#pathview').click({ position: { x: 400, y: 300 } });
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move', async () => (await speed()) > 0.01, 5000);
    await page.keyboard.press('KeyM');
    await waitFor('the mark dialog', () => page.locator('#mark-dialog').isVisible(), 2000);
    await waitFor('the robot to stop when the dialog opens', async () => Math.abs(await speed()) < 0.002, 4000);
    // Space types in the note; it is no e-stop there.
    await page.keyboard.type('weld seam 3');
    expect(await page.locator('#mark-note').inputValue()).toBe('weld seam 3');
    await holdsFor('the robot still, ArrowUp still held', async () => {
      const s = await state();
      return s.mode !== 'estop' && s.cmd.v === 0 && Math.abs(s.modules[0].v) < 0.01;
    }, 1000);
    await page.locator('#mark-cancel').click();
    await page.keyboard.up('ArrowUp');
  });

  it('Space on a focused select is an e-stop', async () => {
    await page.locator('#trace-length').focus();
    await page.keyboard.press('Space');
    await waitFor('the robot e-stopped by Space on the select', () => estopped(A), 3000);
    await releaseAndArm(A);
  });

  it('the release dialog: picking another robot closes it, releasing neither; it releases the robot it names', async () => {
    for (const id of [A, B]) expect((await op().call('POST', `/api/robots/${id}/estop`)).status).toBe(200);
    await pick(page, A);
    await waitFor('the release button', () => page.locator('#release').isVisible(), 3000);
    await page.locator('#release').click();
    expect(await text(page, '#release-robot')).toBe(A);
    // Not modal: the fleet list stays usable while the dialog is open.
    await pick(page, B);
    await waitFor('the release dialog to close when another robot is picked', async () => !(await page.locator('#release-dialog').isVisible()), 2000);
    await holdsFor('both robots still latched', async () => (await estopped(A)) && (await estopped(B)), 800);
    // Opened on sim-2, it releases sim-2 and nothing else.
    await page.locator('#release').click();
    expect(await text(page, '#release-robot')).toBe(B);
    await page.locator('#release-confirm').click();
    await waitFor('sim-2 released', async () => !(await estopped(B)), 3000);
    expect(await estopped(A)).toBe(true);
    await releaseAndArm(A);
    await pick(page, A);
    await armIfShown();
  });

  it('the release dialog releases only the e-stop it was opened for: a newer one closes it, or is refused', async () => {
    const epoch = async () => (await op().json<{ id: string; estop: { epoch: number } }[]>('/api/robots')).find((r) => r.id === A)!.estop.epoch;
    const pageEpoch = () => hook<number | undefined>(`m.models.get('${A}')?.summary?.estop?.epoch`);
    const openDialog = async () => {
      await waitFor('the page to know the e-stop', async () => (await pageEpoch()) === (await epoch()), 3000);
      await page.locator('#release').click();
      await waitFor('the release dialog', () => page.locator('#release-dialog').isVisible(), 2000);
    };
    await pick(page, A);
    expect((await op().call('POST', `/api/robots/${A}/estop`)).status).toBe(200);
    await waitFor('the release button', () => page.locator('#release').isVisible(), 3000);
    // Someone else e-stops it again while the operator reads the dialog: the dialog closes.
    await openDialog();
    expect((await op().call('POST', `/api/robots/${A}/estop`)).status).toBe(200);
    await waitFor('the dialog to close on the newer e-stop', async () => !(await page.locator('#release-dialog').isVisible()), 3000);
    expect(await text(page, `[data-banner="estop:${A}"]`)).toContain('e-stopped again');
    await holdsFor('sim-1 still e-stopped', () => estopped(A), 500);
    // The newer e-stop comes just before the confirmation, faster than the page hears of it
    // (its robot list held back): the server refuses the release, and the e-stop stands.
    await openDialog();
    const held: Route[] = [];
    await page.route('**/api/robots', (r) => {
      held.push(r);
    });
    try {
      expect((await op().call('POST', `/api/robots/${A}/estop`)).status).toBe(200);
      await page.locator('#release-confirm').click();
      await waitFor('the refusal', async () => (await text(page, `[data-banner="estop:${A}"]`)).includes('refused'), 3000);
    } finally {
      await page.unroute('**/api/robots');
      for (const r of held) await r.continue().catch(() => {});
    }
    expect(await text(page, `[data-banner="estop:${A}"]`)).toContain('newer e-stop');
    await holdsFor('sim-1 still e-stopped', () => estopped(A), 500);
    const robots = await op().json<{ id: string; estop: { latched: boolean } }[]>('/api/robots');
    expect(robots.find((r) => r.id === A)!.estop.latched).toBe(true);
    // Opened on the newest e-stop, it releases it.
    await openDialog();
    await page.locator('#release-confirm').click();
    await waitFor('sim-1 released', async () => !(await estopped(A)), 3000);
    await armIfShown();
  });

  it('the release dialog opened before the robot list has caught up with the e-stop stays open, and releases it', async () => {
    const epoch = async () => (await op().json<{ id: string; estop: { epoch: number } }[]>('/api/robots')).find((r) => r.id === A)!.estop.epoch;
    const pageEpoch = () => hook<number | undefined>(`m.models.get('${A}')?.summary?.estop?.epoch`);
    await pick(page, A);
    await waitFor('the page to know the epoch', async () => (await pageEpoch()) === (await epoch()), 3000);
    // The list held back: the e-stop shows from telemetry, the list still has the epoch before.
    const held: Route[] = [];
    await page.route('**/api/robots', (r) => {
      held.push(r);
    });
    try {
      expect((await op().call('POST', `/api/robots/${A}/estop`)).status).toBe(200);
      await waitFor('the release button', () => page.locator('#release').isVisible(), 3000);
      await page.locator('#release').click();
      await waitFor('the release dialog', () => page.locator('#release-dialog').isVisible(), 2000);
      expect(await pageEpoch()).toBeLessThan(await epoch());
    } finally {
      await page.unroute('**/api/robots');
      for (const r of held) await r.continue().catch(() => {});
    }
    await waitFor('the page to catch up with the e-stop', async () => (await pageEpoch()) === (await epoch()), 3000);
    await holdsFor('the dialog open: the e-stop on screen is not a newer one', () => page.locator('#release-dialog').isVisible(), 1500);
    await page.locator('#release-confirm').click();
    await waitFor('sim-1 released', async () => !(await estopped(A)), 3000);
    await armIfShown();
  });

  it('the mark dialog: picking another robot closes it, and no mark goes to that robot', async () => {
    const marks: string[] = [];
    const seen = (r: Request) => {
      if (r.method() === 'POST' && /\/mark$/.test(r.url())) marks.push(new URL(r.url()).pathname);
    };
    page.on('request', seen);
    try {
      await pick(page, A);
      await page.locator('#pathview').click({ position: { x: 400, y: 300 } });
      await page.keyboard.press('KeyM');
      await waitFor('the mark dialog', () => page.locator('#mark-dialog').isVisible(), 2000);
      await page.fill('#mark-note', 'meant for sim-1');
      await pick(page, B);
      await waitFor('the mark dialog to close when another robot is picked', async () => !(await page.locator('#mark-dialog').isVisible()), 2000);
      await sleep(300);
      expect(marks).toEqual([]);
    } finally {
      page.off('request', seen);
      await pick(page, A);
    }
  });
});

describe('e-stops, arming and the lease across robots', () => {
  it('a robot released but not armed again stays disarmed through picking another robot and back', async () => {
    await pick(page, A);
    await armIfShown();
    await ready();
    await page.locator('#estop').click();
    await waitFor('sim-1 e-stopped', () => estopped(A), 3000);
    expect((await op().call('POST', `/api/robots/${A}/estop/release`)).status).toBe(200);
    await waitFor('sim-1 released', async () => !(await estopped(A)), 3000);
    await waitFor('the ARM button', () => page.locator('#arm').isVisible(), 3000);
    // Not armed: away and back.
    await pick(page, B);
    await pick(page, A);
    await waitFor('the teleop socket open again', () => hook<boolean>('m.teleopOpen()'), 10_000);
    expect(await page.locator('#arm').isVisible()).toBe(true);
    expect(await hook<boolean>('m.drive.blocked')).toBe(true);
    await page.keyboard.down('ArrowUp');
    await holdsFor('sim-1 still while ArrowUp is held', async () => Math.abs(await speed(A)) < 0.002, 800);
    await page.keyboard.up('ArrowUp');
    await page.locator('#arm').click();
    await ready();
  });

  it('a failed E-STOP is sent again by itself to the robot it was for, whichever robot is picked by then', async () => {
    await pick(page, A);
    await armIfShown();
    const route = `**/api/robots/${A}/estop`;
    await page.route(route, (r) => r.abort());
    await page.locator('#estop').click();
    const banner = page.locator(`[data-banner="estop:${A}"]`);
    await banner.waitFor({ timeout: 5000 });
    expect(await banner.textContent()).toMatch(/E-STOP of sim-1 FAILED: .*Sending it again every second/);
    expect(await banner.getByRole('button', { name: /Retry E-STOP of sim-1/ }).count()).toBe(1);
    // Another robot picked meanwhile; then the network comes back.
    await pick(page, B);
    expect(await estopped(A)).toBe(false);
    await page.unroute(route);
    await waitFor('sim-1 e-stopped by the page sending it again', () => estopped(A), 5000);
    expect(await estopped(B)).toBe(false);
    await waitFor('the failure cleared once it went through', async () => (await banner.count()) === 0, 3000);
    await releaseAndArm(A);
    await pick(page, A);
    await releaseAndArm(A);
  });

  it('a lease an admin takes stops the page from driving, and nothing starts again when it is given back', async () => {
    await pick(page, A);
    await armIfShown();
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('sim-1 driven by the page', async () => (await speed(A)) > 0.005, 5000);
    const admin = api(server, TOKENS.admin);
    expect((await admin.call('POST', `/api/robots/${A}/cmd`, { v: 0, omega: 0 })).status).toBe(200);
    await waitFor('the page no longer driving', async () => /^NOT DRIVING: admin-1 holds the lease/.test(await text(page, '#drive-state')), 3000);
    expect(await hook<boolean>('m.drive.blocked')).toBe(true);
    await waitFor('sim-1 stopped', async () => Math.abs(await speed(A)) < 0.002, 5000);
    expect((await admin.call('DELETE', `/api/robots/${A}/lease`)).status).toBe(200);
    await waitFor('the lease given back', async () => {
      const robots = await op().json<{ id: string; lease: unknown }[]>('/api/robots');
      return robots.find((r) => r.id === A)?.lease === null;
    }, 3000);
    // ArrowUp still held: it was dropped when the lease went, and does not drive now.
    await holdsFor('sim-1 still, ArrowUp still held', async () => Math.abs(await speed(A)) < 0.002, 1000);
    await page.keyboard.up('ArrowUp');
    await ready();
  });
});

describe('the fleet poll and the robot picked', () => {
  it('a hung robot list is asked one request at a time (the E-STOP POST needs a free connection)', async () => {
    const held: Route[] = [];
    await page.route('**/api/robots', (r) => {
      held.push(r);
    });
    try {
      // The page polls every second; no answer comes for 4.5 s.
      await sleep(4500);
    } finally {
      await page.unroute('**/api/robots');
    }
    const asked = held.length;
    for (const r of held) await r.continue().catch(() => {});
    console.log(`robot list requests started while the first hung: ${asked}`);
    expect(asked).toBe(1);
    // Answered, the poll goes on.
    await waitFor('the robot list read again', async () => {
      const next = page.waitForRequest((r) => r.url().endsWith('/api/robots'), { timeout: 3000 });
      return !!(await next);
    }, 5000);
  });

  it('a robot without RobotInfo: the previous robot\'s gains and joint limits go, and Apply sends them nowhere', async () => {
    const gains = { kp: 1.75, ki: 0.25, kd: 0.5 };
    expect((await op().call('PUT', `/api/robots/${A}/gains`, gains)).status).toBe(200);
    await waitFor('the gains in sim-1\'s RobotInfo', async () => {
      const i = await op().json<{ gains: typeof gains }>(`/api/robots/${A}/info`);
      return i.gains.kp === gains.kp && i.gains.ki === gains.ki && i.gains.kd === gains.kd;
    }, 5000, 100);
    const fresh = await openPage();
    const p = fresh.page;
    // sim-1 with joint stops of 0.6 rad (34°), so that they differ from the default 45°;
    // sim-2 without RobotInfo.
    await fresh.context.route(`**/api/robots/${A}/info`, async (r) => {
      const res = await r.fetch();
      const info = (await res.json()) as { limits: { joint_max: number } };
      info.limits.joint_max = 0.6;
      await r.fulfill({ response: res, json: info });
    });
    await fresh.context.route(`**/api/robots/${B}/info`, (r) =>
      r.fulfill({ status: 404, contentType: 'application/json', body: JSON.stringify({ error: `no RobotInfo from ${B}` }) }),
    );
    const puts: { url: string; body: unknown }[] = [];
    p.on('request', (r) => {
      if (r.method() === 'PUT' && r.url().endsWith('/gains')) puts.push({ url: new URL(r.url()).pathname, body: r.postDataJSON() });
    });
    const stop0 = () => text(p, '#joints .joint[data-joint="0"] .gauge-scale span:first-child');
    try {
      await goLive(p);
      await waitFor('sim-1 picked', async () => (await text(p, '#robot-name')) === A, 5000);
      await waitFor('sim-1\'s gains shown', async () => (await text(p, '#gains-now')) === 'Kp 1.75 · Ki 0.25 · Kd 0.5', 5000);
      expect(await p.locator('#kp').inputValue()).toBe('1.75');
      await waitFor('sim-1\'s joint stops', async () => (await stop0()) === '−34° stop', 5000);
      await pick(p, B);
      await waitFor('the page to say sim-2 has no RobotInfo', async () => /No RobotInfo for sim-2/.test(await text(p, '#banners')), 3000);
      await waitFor('no gains shown for sim-2', async () => (await text(p, '#gains-now')) === '—', 3000);
      for (const k of ['#kp', '#ki', '#kd']) expect(await p.locator(k).inputValue()).toBe('');
      expect(await stop0()).toBe('−45° stop');
      await p.locator('#gains-apply').click();
      await sleep(500);
      expect(puts).toEqual([]);
      // Gains typed for sim-2 go to sim-2.
      await p.fill('#kp', '0.4');
      await p.fill('#ki', '0');
      await p.fill('#kd', '0');
      await p.locator('#gains-apply').click();
      await waitFor('the typed gains sent', () => puts.length > 0, 3000);
      expect(puts).toEqual([{ url: `/api/robots/${B}/gains`, body: { kp: 0.4, ki: 0, kd: 0 } }]);
    } finally {
      await fresh.context.close();
    }
  });

  it('a robot two agents claim: the server\'s problem is shown for it, and marked in the fleet list', async () => {
    const problem = `2 agents publish states as \`${B}\`: stop all but one, or give the others their own --id; driving is refused meanwhile`;
    await page.route('**/api/robots', async (r) => {
      const res = await r.fetch();
      const list = (await res.json()) as { id: string; publishers?: number; problem?: string | null }[];
      for (const x of list) if (x.id === B) Object.assign(x, { publishers: 2, problem });
      await r.fulfill({ response: res, json: list });
    });
    const marker = (id: string) => page.locator(`.fleet-item[data-robot="${id}"] .fleet-problem`);
    const banner = page.locator('[data-banner="problem"]');
    try {
      await pick(page, A);
      await waitFor('the marker on sim-2 in the fleet list', () => marker(B).isVisible(), 3000);
      expect(await marker(A).isVisible()).toBe(false);
      expect(await banner.count()).toBe(0);
      await pick(page, B);
      await waitFor('the problem banner', () => banner.isVisible(), 3000);
      expect(await banner.textContent()).toContain(problem);
      expect(await banner.getAttribute('class')).toMatch(/\berror\b/);
      // Above the news (the released e-stop, the dialog closed): the gravest banner first.
      expect(await page.locator('#banners > .banner').first().getAttribute('data-banner')).toBe('problem');
      await page.screenshot({ path: screenshotPath('s-01-problem') });
      await pick(page, A);
      await waitFor('no problem banner for sim-1', async () => (await banner.count()) === 0, 2000);
    } finally {
      await page.unroute('**/api/robots');
    }
    await waitFor('the marker gone once the server says nothing is wrong', async () => !(await marker(B).isVisible()), 3000);
  });
});

describe('banners', () => {
  it('an error frame repeated 30 times a second sets its banner once: the live region is not re-read', async () => {
    const fresh = await openPage();
    // sim-1's teleop socket, passed through both ways, with the server's error frames added.
    let say: ((frame: string) => void) | undefined;
    await fresh.page.routeWebSocket(new RegExp(`/api/robots/${A}/teleop`), (ws) => {
      ws.connectToServer();
      say = (frame) => ws.send(frame);
    });
    try {
      await goLive(fresh.page);
      await pick(fresh.page, A);
      await waitFor('the teleop socket routed', () => say !== undefined, 5000);
      await fresh.page.evaluate(() => {
        const w = window as unknown as { bannerChanges: number };
        w.bannerChanges = 0;
        new MutationObserver((records) => (w.bannerChanges += records.length)).observe(document.getElementById('banners')!, {
          childList: true,
          subtree: true,
          characterData: true,
          attributes: true,
        });
      });
      const frame = JSON.stringify({ type: 'error', error: 'the lease is held by op-2 (teleop)', seq: null });
      for (let k = 0; k < 60; k++) {
        say!(frame);
        await sleep(33);
      }
      const banner = fresh.page.locator('[data-banner="teleop"]');
      await waitFor('the refusal shown', () => banner.isVisible(), 3000);
      expect(await banner.textContent()).toContain('the lease is held by op-2 (teleop)');
      const changes = await fresh.page.evaluate(() => (window as unknown as { bannerChanges: number }).bannerChanges);
      // The banner's insertion (and whatever else the page says meanwhile), not 60 rewrites.
      expect(changes).toBeLessThan(10);
      // Other words do show.
      say!(JSON.stringify({ type: 'error', error: 'speed is not a finite number', seq: null }));
      await waitFor('the new refusal shown', async () => ((await banner.textContent()) ?? '').includes('speed is not a finite number'), 3000);
    } finally {
      await fresh.context.close();
    }
  });
});

describe('a teleop socket the server refuses', () => {
  it('handshakes refused again and again (the server at its WebSocket limit) are said in a banner', async () => {
    // One socket in all: the page's telemetry takes it, and every teleop handshake gets 503.
    const tight = await startServer(1, '127.0.0.1:0', ['[http]', 'max_websockets = 1']);
    const tightHost = await pageHost(tight);
    const fresh = await openPage();
    try {
      await fresh.page.goto(`${tightHost.base}/#token=${encodeURIComponent(TOKENS.operator)}`);
      const banner = fresh.page.locator('[data-banner="teleop-closed"]');
      await waitFor('the refusal banner', () => banner.isVisible(), 10_000);
      expect(await banner.textContent()).toContain('keeps failing to connect');
      expect(await banner.getAttribute('class')).toMatch(/\berror\b/);
      await fresh.page.screenshot({ path: screenshotPath('s-03-teleop-refused') });
    } finally {
      await fresh.context.close();
      await tightHost.stop();
      await tight.stop();
    }
  });
});

describe('the fleet list', () => {
  it('a robot whose states stop coming shows NO TELEMETRY, not the mode it last had, until they come again', async () => {
    const fresh = await openPage();
    // The network between the page and the server, for sim-2's telemetry: its states can be
    // held back while the socket stays open (a stalled link, a hung agent).
    let pass = true;
    await fresh.page.routeWebSocket(new RegExp(`/api/robots/${B}/telemetry`), (ws) => {
      const real = ws.connectToServer();
      real.onMessage((m) => {
        if (pass) ws.send(m);
      });
    });
    const pill = (id: string) => fresh.page.locator(`.fleet-item[data-robot="${id}"] .pill:not(.fleet-problem)`);
    const word = async (id: string) => ((await pill(id).textContent()) ?? '').trim();
    try {
      await goLive(fresh.page);
      await waitFor('sim-2 shows a mode', async () => !['', '—', 'NO TELEMETRY'].includes(await word(B)), 5000);
      pass = false;
      await waitFor('NO TELEMETRY on sim-2', async () => (await word(B)) === 'NO TELEMETRY', 3000);
      expect(await pill(B).getAttribute('class')).toMatch(/\bmode-stale\b/);
      // Nor does its card, or the drive panel when it is picked, show its last speed as now.
      const meta = () => fresh.page.locator(`.fleet-item[data-robot="${B}"] .fmeta`).textContent();
      await waitFor('no speed on the stale card', async () => /speed —/.test((await meta()) ?? ''), 3000);
      await pick(fresh.page, B);
      await waitFor('no clamped command shown for the stale robot', async () => (await text(fresh.page, '#cmd-v')) === '—', 3000);
      // The other robot's states still come: it shows its mode.
      expect(['', '—', 'NO TELEMETRY']).not.toContain(await word(A));
      await fresh.page.screenshot({ path: screenshotPath('s-02-fleet-stale') });
      pass = true;
      await waitFor('sim-2 shows its mode again', async () => !['', '—', 'NO TELEMETRY'].includes(await word(B)), 3000);
    } finally {
      await fresh.context.close();
    }
  });
});

describe('the review page', () => {
  it('a review chunk that fails to load shows an error banner, not a blank page', async () => {
    const fresh = await openPage();
    const errors: string[] = [];
    fresh.page.on('pageerror', (e) => errors.push(e.message));
    await fresh.context.route(/\/assets\/review-[^/]*\.js$/, (r) => r.abort());
    try {
      await fresh.page.goto(`${host.base}/sessions#token=${encodeURIComponent(TOKENS.viewer)}`);
      const banner = fresh.page.locator('.banner.error');
      await waitFor('the error banner', () => banner.isVisible(), 5000);
      expect(await banner.textContent()).toMatch(/Cannot load the review page/);
      // The live page's controls (an E-STOP that would do nothing) are not shown in its place.
      expect(await fresh.page.locator('#estop').isVisible()).toBe(false);
      await fresh.page.screenshot({ path: screenshotPath('s-02-review-failed') });
      await sleep(200);
      expect(errors).toEqual([]);
    } finally {
      await fresh.context.close();
    }
  });
});
