// The operator page in a real browser against a real msmr-server with one simulated robot,
// each result checked through the HTTP API (and the session file), not only on the page.
// The tests share one server and run in order; each leaves the robot stopped and unlatched.
import { afterAll, afterEach, beforeAll, describe, expect, it } from 'vitest';
import type { Browser, BrowserContext, Page } from 'playwright-core';
import { readdirSync } from 'node:fs';
import { join } from 'node:path';
import {
  api,
  exportTopic,
  holdsFor,
  launchBrowser,
  pageHost,
  screenshotPath,
  startServer,
  TOKENS,
  waitFor,
  type PageHost,
  type Server,
} from './harness';

const ROBOT = 'sim-1';

interface StateLite {
  mode: string;
  modules: { x: number; y: number; v: number }[];
  cmd: { v: number; omega: number };
  last_cmd: { seq: number | null; source: string; received_ns: number } | null;
}

let server: Server;
let host: PageHost;
let browser: Browser;

let page: Page;
const op = () => api(server);
const state = () => op().json<StateLite>(`/api/robots/${ROBOT}/state`);
const speed = async () => (await state()).modules[0].v;

/** A fake gamepad, driven from the test through window.__pad. */
const GAMEPAD_MOCK = () => {
  // Every Content-Security-Policy violation, for the last test.
  const csp: string[] = [];
  (window as unknown as { __csp: string[] }).__csp = csp;
  document.addEventListener('securitypolicyviolation', (e) => csp.push(`${e.violatedDirective} ${e.blockedURI}`));
  const pad = {
    connected: false,
    axes: [0, 0, 0, 0],
    pressed: new Array(17).fill(false) as boolean[],
  };
  (window as unknown as { __pad: typeof pad }).__pad = pad;
  Object.defineProperty(navigator, 'getGamepads', {
    value: () => {
      if (!pad.connected) return [null, null, null, null];
      return [
        {
          index: 0,
          id: 'Mock pad (STANDARD GAMEPAD)',
          connected: true,
          mapping: 'standard',
          timestamp: performance.now(),
          axes: pad.axes.slice(),
          buttons: pad.pressed.map((p) => ({ pressed: p, touched: p, value: p ? 1 : 0 })),
        },
        null,
        null,
        null,
      ];
    },
  });
};

async function openPage(token: string): Promise<{ context: BrowserContext; page: Page }> {
  const context = await browser.newContext({ viewport: { width: 1600, height: 1000 }, deviceScaleFactor: 1 });
  await context.addInitScript(GAMEPAD_MOCK);
  const p = await context.newPage();
  p.on('pageerror', (e) => console.error('page error:', e.message));
  await p.goto(`${host.base}/#token=${encodeURIComponent(token)}`);
  await p.locator(`.fleet-item[data-robot="${ROBOT}"]`).waitFor({ timeout: 20_000 });
  return { context, page: p };
}

const modeText = () => page.locator('#mode-word').textContent();
const hook = <T>(fn: string) => page.evaluate(`(() => { const m = window.msmr; return ${fn}; })()`) as Promise<T>;

/** Nobody commands motion (the command in force is zero) and the robot is not driving (a
 * chain stopped in a bend may creep a millimetre a second while its followers settle). */
async function notDriven(): Promise<boolean> {
  const st = await state();
  return st.cmd.v === 0 && st.cmd.omega === 0 && Math.abs(st.modules[0].v) < 0.01;
}

/** Releases every key the tests press, so that one failure does not leave a key down (a key
 * pressed again while down is an auto-repeat, which the page rightly ignores). */
async function releaseKeys(p: Page = page): Promise<void> {
  for (const k of ['ArrowUp', 'ArrowLeft', 'KeyW']) await p.keyboard.up(k);
}

async function waitStill(what: string): Promise<void> {
  await waitFor(what, async () => Math.abs(await speed()) < 0.002, 8000);
}

/** Waits until the page may drive (teleop open, telemetry fresh, nothing blocking). */
async function ready(): Promise<void> {
  await waitFor('the page to be ready to drive', () => hook<boolean>('m.teleopOpen() && !m.drive.blocked'), 15_000);
}

beforeAll(async () => {
  server = await startServer(1);
  host = await pageHost(server);
  console.log(`page served by ${host.mode} at ${host.base}; server ${server.origin}${host.why ? ` (${host.why})` : ''}`);
  browser = await launchBrowser();
  ({ page } = await openPage(TOKENS.operator));
});

afterEach(async () => {
  await releaseKeys().catch(() => {});
});

afterAll(async () => {
  await browser?.close();
  await host?.stop();
  await server?.stop();
});

describe('operator page', () => {
  it('the robot appears in the list and the API agrees', async () => {
    const robots = await op().json<{ id: string; online: boolean }[]>('/api/robots');
    expect(robots.map((r) => r.id)).toContain(ROBOT);
    await waitFor('the robot online in the page', async () => /IDLE|WATCHDOG/.test((await modeText()) ?? ''), 20_000);
    expect(await page.locator('#robot-name').textContent()).toBe(ROBOT);
    // The token left the address bar.
    expect(page.url()).not.toContain('token');
    await page.screenshot({ path: screenshotPath('01-idle') });
  });

  it('the page runs under the strict CSP (no violations)', async () => {
    const res = await page.request.get(`${host.base}/`);
    const csp = res.headers()['content-security-policy'] ?? '';
    console.log(`page CSP: ${csp || '(none)'}`);
    // The effective source list of a directive: its own, else default-src's.
    const directive = (name: string) => {
      const parts = csp.split(';').map((d) => d.trim().split(/\s+/));
      return (parts.find((d) => d[0] === name) ?? parts.find((d) => d[0] === 'default-src'))?.slice(1) ?? [];
    };
    for (const d of ['script-src', 'connect-src', 'style-src']) {
      expect(directive(d)).toContain("'self'");
      expect(directive(d)).not.toContain("'unsafe-inline'");
      expect(directive(d)).not.toContain("'unsafe-eval'");
    }
    const html = await res.text();
    expect(html).not.toMatch(/<script(?![^>]*\bsrc=)[^>]*>/);
    expect(html).not.toMatch(/\sstyle=/);
    expect(html).not.toMatch(/\son[a-z]+=/);
    expect(await page.evaluate('window.__csp')).toEqual([]);
  });

  it('without a token the page asks for one, and a pasted token works', async () => {
    const context = await browser.newContext({ viewport: { width: 1280, height: 800 } });
    const p = await context.newPage();
    try {
      await p.goto(`${host.base}/`);
      await waitFor('the token prompt', () => p.locator('#token-dialog').isVisible(), 5000);
      await p.screenshot({ path: screenshotPath('00-token-prompt') });
      await p.fill('#token-input', 'not-a-token');
      await p.locator('#token-ok').click();
      await waitFor('the prompt again for a refused token', async () => /refused/.test((await p.locator('#token-why').textContent()) ?? ''), 5000);
      await p.fill('#token-input', TOKENS.viewer);
      await p.locator('#token-ok').click();
      await p.locator(`.fleet-item[data-robot="${ROBOT}"]`).waitFor({ timeout: 10_000 });
      expect(await p.evaluate('sessionStorage.length')).toBe(1);
    } finally {
      await context.close();
    }
  });

  it('the canvas draws the chain', async () => {
    const px = await page.evaluate(() => {
      const c = document.getElementById('pathview') as HTMLCanvasElement;
      const d = c.getContext('2d')!.getImageData(0, 0, c.width, c.height).data;
      let joint = 0;
      let frontBody = 0;
      let followerBody = 0;
      let wheel = 0;
      for (let i = 0; i < d.length; i += 4) {
        const [r, g, b] = [d[i], d[i + 1], d[i + 2]];
        if (r > 240 && g > 200 && g < 225 && b < 30) joint++; // #ffd60a
        if (b > 200 && r < 150 && g < 190 && r > 90) frontBody++; // translucent blue on light
        if (r > 220 && g > 130 && g < 175 && b > 130 && b < 175) followerBody++; // translucent red
        if (r < 40 && g < 40 && b < 40) wheel++;
      }
      return { joint, frontBody, followerBody, wheel };
    });
    expect(px.joint).toBeGreaterThan(20);
    expect(px.frontBody).toBeGreaterThan(200);
    expect(px.followerBody).toBeGreaterThan(200);
    expect(px.wheel).toBeGreaterThan(50);
  });

  it('holding a key drives; releasing sends a zero that reaches the robot within 100 ms', async () => {
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move forward', async () => (await speed()) > 0.01, 5000);
    const s = await state();
    expect(s.last_cmd?.source).toBe('teleop');
    expect(s.mode).toBe('teleop');
    await page.screenshot({ path: screenshotPath('02-driving') });
    const releasedMs = Date.now();
    await page.keyboard.up('ArrowUp');
    const zero = await waitFor('the zero frame', () => hook<{ seq: number; v: number } | undefined>('m.lastSent()').then((f) => (f && f.v === 0 ? f : undefined)), 1000, 2);
    const got = await waitFor('the zero to reach the robot', async () => {
      const st = await state();
      return st.last_cmd && (st.last_cmd.seq ?? 0) >= zero.seq ? st : undefined;
    }, 2000, 5);
    const delayMs = got.last_cmd!.received_ns / 1e6 - releasedMs;
    console.log(`key release to zero received by the agent: ${delayMs.toFixed(1)} ms`);
    expect(delayMs).toBeLessThan(100);
    await waitStill('the robot to stop after release');
  });

  it('while a key is held the page shows where the chain will go (server-side preview)', async () => {
    await ready();
    const answered = page.waitForResponse(
      (r) => r.url().endsWith('/api/robots/sim-1/preview') && r.request().method() === 'POST',
      { timeout: 5000 },
    );
    await page.keyboard.down('ArrowUp');
    await page.keyboard.down('ArrowLeft');
    const response = await answered;
    expect(response.status()).toBe(200);
    const body = (await response.json()) as { modules: { x: number; y: number }[][]; horizon_s: number };
    expect(body.horizon_s).toBe(3);
    expect(body.modules.length).toBe(2);
    expect(body.modules[0].length).toBeGreaterThan(10);
    // The page draws a preview that goes somewhere: forward and to the left of the front module.
    const reach = () =>
      hook<number>(
        '(() => { const p = m.path.preview; if (!p) return 0; const a = p[0][0], b = p[0][p[0].length - 1]; return Math.hypot(b[0] - a[0], b[1] - a[1]); })()',
      );
    await waitFor('a preview that reaches ahead', async () => (await reach()) > 0.05, 5000);
    await waitFor('the robot moving', async () => (await speed()) > 0.02, 5000);
    // Two animation frames: the path view has drawn what it was given.
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    await page.screenshot({ path: screenshotPath('02b-preview') });
    await page.keyboard.up('ArrowLeft');
    await page.keyboard.up('ArrowUp');
    await waitStill('the robot to stop after release');
  });

  it('blur while a key is held stops the robot, and it does not resume', async () => {
    await ready();
    await page.keyboard.down('KeyW');
    await waitFor('the robot to move', async () => (await speed()) > 0.01, 5000);
    await page.evaluate(() => window.dispatchEvent(new Event('blur')));
    await waitStill('the robot to stop after blur');
    const frames = await hook<number>('m.framesSent()');
    // The key is still down: nothing may resume by itself.
    await holdsFor('the robot staying still', notDriven, 1500);
    expect(await hook<number>('m.framesSent()')).toBe(frames);
    expect(await page.locator('#drive-state').textContent()).toMatch(/STOPPED|NOT DRIVING/);
    await page.keyboard.up('KeyW');
  });

  it('a hidden page (visibilitychange) stops the robot while a key is held', async () => {
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move', async () => (await speed()) > 0.01, 5000);
    await page.evaluate(() => {
      Object.defineProperty(document, 'visibilityState', { value: 'hidden', configurable: true });
      document.dispatchEvent(new Event('visibilitychange'));
    });
    await waitStill('the robot to stop when the page is hidden');
    await page.evaluate(() => {
      Object.defineProperty(document, 'visibilityState', { value: 'visible', configurable: true });
      document.dispatchEvent(new Event('visibilitychange'));
    });
    const frames = await hook<number>('m.framesSent()');
    await holdsFor('the robot still when visible again with the key held', notDriven, 1000);
    expect(await hook<number>('m.framesSent()')).toBe(frames);
    await page.keyboard.up('ArrowUp');
  });

  it('the on-screen joystick drives by pointer events, release stops', async () => {
    await ready();
    const box = (await page.locator('#pad').boundingBox())!;
    const cx = box.x + box.width / 2;
    const cy = box.y + box.height / 2;
    await page.mouse.move(cx, cy);
    await page.mouse.down();
    await page.mouse.move(cx, cy - box.height * 0.4, { steps: 4 });
    await waitFor('the robot to move by joystick', async () => (await speed()) > 0.01, 5000);
    await page.screenshot({ path: screenshotPath('03-joystick') });
    await page.mouse.up();
    await waitStill('the robot to stop after the pad is released');
    // pointercancel (the browser taking the pointer away) counts as release too.
    await ready();
    await page.mouse.move(cx, cy);
    await page.mouse.down();
    await page.mouse.move(cx, cy - box.height * 0.4, { steps: 4 });
    await waitFor('the robot to move by joystick again', async () => (await speed()) > 0.01, 5000);
    await page.evaluate(() => {
      const pad = document.getElementById('pad')!;
      pad.dispatchEvent(new PointerEvent('pointercancel', { pointerId: 1, bubbles: true, pointerType: 'mouse' }));
    });
    await waitStill('the robot to stop on pointercancel');
    await page.mouse.up();
  });

  it('the joystick drives by touch', async () => {
    await ready();
    const box = (await page.locator('#pad').boundingBox())!;
    const cx = box.x + box.width / 2;
    const cy = box.y + box.height / 2;
    const cdp = await page.context().newCDPSession(page);
    try {
      await cdp.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: [{ x: cx, y: cy }] });
      for (let k = 1; k <= 4; k++) {
        await cdp.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: [{ x: cx, y: cy - box.height * 0.1 * k }] });
      }
      await waitFor('the robot to move by touch', async () => (await speed()) > 0.01, 5000);
      await cdp.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
      await waitStill('the robot to stop when the finger lifts');
    } finally {
      await cdp.detach();
    }
  });

  it('a gamepad without the deadman does not drive; with it, it does', async () => {
    await ready();
    await page.evaluate(() => {
      const p = (window as unknown as { __pad: { connected: boolean; axes: number[]; pressed: boolean[] } }).__pad;
      p.connected = true;
      p.axes[1] = -1; // full forward
    });
    await waitFor('the page to see the pad', async () => /deadman/.test((await page.locator('#gamepad').textContent()) ?? ''), 3000);
    const frames = await hook<number>('m.framesSent()');
    await holdsFor('the robot staying still without the deadman', notDriven, 1500);
    expect(await hook<number>('m.framesSent()')).toBe(frames);
    // The same pad with the deadman held drives: the mock works.
    await page.evaluate(() => {
      (window as unknown as { __pad: { pressed: boolean[] } }).__pad.pressed[4] = true;
    });
    await waitFor('the robot to move with the deadman', async () => (await speed()) > 0.01, 5000);
    await page.evaluate(() => {
      const p = (window as unknown as { __pad: { connected: boolean; axes: number[]; pressed: boolean[] } }).__pad;
      p.pressed[4] = false;
    });
    await waitStill('the robot to stop when the deadman is let go');
    // Pressed again it drives; unplugging the pad while driving stops it.
    await page.evaluate(() => {
      (window as unknown as { __pad: { pressed: boolean[] } }).__pad.pressed[4] = true;
    });
    await waitFor('the robot to move again with the deadman', async () => (await speed()) > 0.01, 5000);
    // The window loses the focus with no blur reaching the page (browsers that keep updating
    // pads there): the pad stops driving, held or pressed again, until the page has it back.
    await page.evaluate(() => {
      (document as unknown as { hasFocus: () => boolean }).hasFocus = () => false;
    });
    await waitStill('the robot to stop when the page is not focused');
    const setDeadman = (down: boolean) =>
      page.evaluate((d) => {
        (window as unknown as { __pad: { pressed: boolean[] } }).__pad.pressed[4] = d;
      }, down);
    await setDeadman(false);
    await setDeadman(true);
    await holdsFor('the robot staying still for an unfocused page', notDriven, 1000);
    await page.evaluate(() => {
      delete (document as unknown as { hasFocus?: unknown }).hasFocus;
    });
    await holdsFor('the robot staying still until the deadman is pressed again', notDriven, 500);
    await setDeadman(false);
    await waitFor('the page to see the deadman let go', async () => /deadman/.test((await page.locator('#gamepad').textContent()) ?? ''), 3000);
    await setDeadman(true);
    await waitFor('the robot to move with the focus back', async () => (await speed()) > 0.01, 5000);
    await page.evaluate(() => {
      (window as unknown as { __pad: { connected: boolean } }).__pad.connected = false;
    });
    await waitStill('the robot to stop when the pad is unplugged');
    await page.evaluate(() => {
      const p = (window as unknown as { __pad: { axes: number[]; pressed: boolean[] } }).__pad;
      p.pressed[4] = false;
      p.axes[1] = 0;
    });
  });

  it('E-STOP latches, the page shows it from telemetry, release needs the confirmation and ARM', async () => {
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move', async () => (await speed()) > 0.01, 5000);
    await page.locator('#estop').click();
    await page.keyboard.up('ArrowUp');
    await waitFor('the robot e-stopped', async () => (await state()).mode === 'estop', 3000);
    await waitFor('the page to show E-STOPPED', async () => (await modeText()) === 'E-STOPPED', 3000);
    await waitStill('the robot to stop on e-stop');
    await page.screenshot({ path: screenshotPath('04-estopped') });
    // Release asks first; Cancel leaves the latch.
    await page.locator('#release').click();
    await expect(page.locator('#release-dialog').isVisible()).resolves.toBe(true);
    await page.screenshot({ path: screenshotPath('05-release-confirm') });
    await page.locator('#release-cancel').click();
    await holdsFor('the latch after Cancel', async () => (await state()).mode === 'estop', 800);
    await page.locator('#release').click();
    await page.locator('#release-confirm').click();
    await waitFor('the robot released', async () => (await state()).mode !== 'estop', 3000);
    // Released, but the page does not drive until the operator arms it.
    await waitFor('the ARM button', () => page.locator('#arm').isVisible(), 3000);
    await page.screenshot({ path: screenshotPath('06-needs-arm') });
    await page.keyboard.down('ArrowUp');
    await holdsFor('no driving before ARM', notDriven, 800);
    await page.keyboard.up('ArrowUp');
    await page.locator('#arm').click();
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move after ARM', async () => (await speed()) > 0.01, 5000);
    await page.keyboard.up('ArrowUp');
    await waitStill('the robot to stop');
  });

  it('Space is an e-stop key', async () => {
    await page.locator('#pathview').click({ position: { x: 400, y: 300 } });
    await page.keyboard.press('Space');
    await waitFor('the robot e-stopped by Space', async () => (await state()).mode === 'estop', 3000);
    const r = await op().call('POST', `/api/robots/${ROBOT}/estop/release`);
    expect(r.status).toBe(200);
    await waitFor('released', async () => (await state()).mode !== 'estop', 3000);
    await waitFor('the ARM button', () => page.locator('#arm').isVisible(), 3000);
    await page.locator('#arm').click();
  });

  it('gamepad B is an e-stop button', async () => {
    await page.evaluate(() => {
      const p = (window as unknown as { __pad: { connected: boolean; axes: number[]; pressed: boolean[] } }).__pad;
      p.connected = true;
      p.axes[1] = 0;
      p.pressed.fill(false);
    });
    await waitFor('the page to see the pad', async () => /deadman/.test((await page.locator('#gamepad').textContent()) ?? ''), 3000);
    await page.evaluate(() => {
      (window as unknown as { __pad: { pressed: boolean[] } }).__pad.pressed[1] = true;
    });
    try {
      await waitFor('the robot e-stopped by the pad', async () => (await state()).mode === 'estop', 3000);
    } finally {
      await page.evaluate(() => {
        const p = (window as unknown as { __pad: { connected: boolean; pressed: boolean[] } }).__pad;
        p.pressed[1] = false;
        p.connected = false;
      });
    }
    expect((await op().call('POST', `/api/robots/${ROBOT}/estop/release`)).status).toBe(200);
    await waitFor('released', async () => (await state()).mode !== 'estop', 3000);
    await waitFor('the ARM button', () => page.locator('#arm').isVisible(), 3000);
    await page.locator('#arm').click();
  });

  it('a gains edit shows in RobotInfo', async () => {
    const info = await op().get<{ gains: { kp: number; ki: number; kd: number } }>(`/api/robots/${ROBOT}/info`);
    expect(info.status).toBe(200);
    const want = { kp: 1.25, ki: 0.5, kd: 0.125 };
    await page.fill('#kp', String(want.kp));
    await page.fill('#ki', String(want.ki));
    await page.fill('#kd', String(want.kd));
    await page.locator('#gains-apply').click();
    await waitFor('the new gains in RobotInfo', async () => {
      const i = await op().json<{ gains: typeof want }>(`/api/robots/${ROBOT}/info`);
      return i.gains.kp === want.kp && i.gains.ki === want.ki && i.gains.kd === want.kd;
    }, 5000, 100);
    await waitFor('the page to say they are in force', async () => /In force/.test((await page.locator('#gains-msg').textContent()) ?? ''), 5000);
    expect(await page.locator('#gains-now').textContent()).toBe('Kp 1.25 · Ki 0.5 · Kd 0.125');
  });

  it('a mark lands in the session file', async () => {
    const note = `weld crack e2e ${Date.now()}`;
    await page.locator('#pathview').click({ position: { x: 400, y: 300 } });
    await page.keyboard.press('KeyM');
    await waitFor('the mark dialog', () => page.locator('#mark-dialog').isVisible(), 2000);
    await page.fill('#mark-note', note);
    await page.keyboard.press('Enter');
    await waitFor('the page to confirm the mark', async () => /Marked/.test((await page.locator('#banners').textContent()) ?? ''), 3000);
    const found = await waitFor('the mark event in the session file', () => {
      const files = readdirSync(server.dataDir).filter((f) => f.startsWith(ROBOT) && f.endsWith('.mcap'));
      for (const f of files) {
        const events = exportTopic(join(server.dataDir, f), `/robot/${ROBOT}/event`);
        const hit = events.find((e) => e.message.kind === 'mark' && JSON.stringify(e.message).includes(note));
        if (hit) return hit;
      }
      return undefined;
    }, 8000, 500);
    expect(found.message.kind).toBe('mark');
  });

  it("another operator's lease and e-stop: shown by name, gains refused, release refused with the server's word", async () => {
    const op2 = api(server, TOKENS.operator2);
    // operator-2 holds the lease over the API with zero commands (nothing moves).
    let holding = true;
    const keep = (async () => {
      while (holding) {
        await op2.call('POST', `/api/robots/${ROBOT}/cmd`, { v: 0, omega: 0 });
        await new Promise((r) => setTimeout(r, 250));
      }
    })();
    try {
      await waitFor('the page to name the other holder', async () => /operator-2 \(api\)/.test((await page.locator('#lease').textContent()) ?? ''), 5000);
      await page.fill('#kp', '1.5');
      await page.locator('#gains-apply').click();
      await waitFor('the gains refusal', async () => /Refused: .*lease/.test((await page.locator('#gains-msg').textContent()) ?? ''), 5000);
      // What is in force is not what was refused.
      await waitFor('the gains in force unchanged', async () => /Kp 1\.25 /.test((await page.locator('#gains-now').textContent()) ?? ''), 3000);
      await page.screenshot({ path: screenshotPath('07a-other-holder') });
    } finally {
      holding = false;
      await keep;
    }
    await op2.call('DELETE', `/api/robots/${ROBOT}/lease`);
    // operator-2 engages the e-stop; this page may not release it.
    expect((await op2.call('POST', `/api/robots/${ROBOT}/estop`)).status).toBe(200);
    await waitFor('the page to show E-STOPPED', async () => (await modeText()) === 'E-STOPPED', 3000);
    await waitFor('the release button', () => page.locator('#release').isVisible(), 3000);
    await page.locator('#release').click();
    await page.locator('#release-confirm').click();
    await waitFor('the refusal on the page', async () => /Release of [a-z0-9-]+ refused/.test((await page.locator('#banners').textContent()) ?? ''), 3000);
    expect((await state()).mode).toBe('estop');
    const direct = await op().call<{ error: string }>('POST', `/api/robots/${ROBOT}/estop/release`);
    expect(direct.status).toBe(403);
    await page.screenshot({ path: screenshotPath('07b-release-refused') });
    expect((await op2.call('POST', `/api/robots/${ROBOT}/estop/release`)).status).toBe(200);
    await waitFor('released', async () => (await state()).mode !== 'estop', 3000);
    await waitFor('the ARM button', () => page.locator('#arm').isVisible(), 3000);
    await page.locator('#arm').click();
    await page.fill('#kp', '1.25');
    await page.locator('#gains-apply').click();
    await waitFor('gains accepted again', async () => /In force/.test((await page.locator('#gains-msg').textContent()) ?? ''), 5000);
  });

  it('a viewer token gets the page read-only and cannot drive', async () => {
    const viewer = await openPage(TOKENS.viewer);
    const vp = viewer.page;
    try {
      await waitFor('the viewer page to show the robot', async () => /IDLE|WATCHDOG|TELEOP/.test((await vp.locator('#mode-word').textContent()) ?? ''), 10_000);
      const who = await api(server, TOKENS.viewer).get('/api/whoami');
      expect(who.status).toBe(200);
      await waitFor('read-only state', async () => /READ-ONLY/.test((await vp.locator('#drive-state').textContent()) ?? ''), 5000);
      expect(await vp.locator('#pad').isVisible()).toBe(false);
      expect(await vp.locator('#mark').isVisible()).toBe(false);
      expect(await vp.locator('#estop').isDisabled()).toBe(true);
      await vp.keyboard.down('ArrowUp');
      await holdsFor('the robot staying still for the viewer', notDriven, 1500);
      await vp.keyboard.up('ArrowUp');
      expect(await vp.evaluate('window.msmr.framesSent()')).toBe(0);
      await vp.screenshot({ path: screenshotPath('07-viewer') });
    } finally {
      await viewer.context.close();
    }
  });

  it('the page draws the traces after driving a turn', async () => {
    await ready();
    await page.keyboard.down('ArrowUp');
    await page.keyboard.down('ArrowLeft');
    await waitFor('the robot to turn', async () => Math.abs((await state()).cmd.omega) > 0.01, 5000);
    const start = await state();
    await waitFor('some travel', async () => {
      const s = await state();
      // Well past the chain's own length, so the followers no longer cover the front's trace.
      return Math.hypot(s.modules[0].x - start.modules[0].x, s.modules[0].y - start.modules[0].y) > 0.6;
    }, 20_000, 100);
    await page.keyboard.up('ArrowLeft');
    await page.keyboard.up('ArrowUp');
    await waitStill('the robot to stop');
    await page.locator('#view-fit').click();
    await page.screenshot({ path: screenshotPath('08-trace') });
    const px = await page.evaluate(() => {
      const c = document.getElementById('pathview') as HTMLCanvasElement;
      const d = c.getContext('2d')!.getImageData(0, 0, c.width, c.height).data;
      let blue = 0;
      let red = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (d[i] < 60 && d[i + 1] > 70 && d[i + 1] < 110 && d[i + 2] > 230) blue++; // #1f5bff
        if (d[i] > 200 && d[i + 1] < 60 && d[i + 2] < 60) red++; // #d62828
      }
      return { blue, red };
    });
    expect(px.blue).toBeGreaterThan(150);
    expect(px.red).toBeGreaterThan(100);
  });

  it('path view: wheel zoom, drag pan leaves follow mode, Follow re-centres, trace clear', async () => {
    const canvas = page.locator('#pathview');
    const box = (await canvas.boundingBox())!;
    if (!(await hook<boolean>('m.path.follow'))) await page.locator('#view-follow').click();
    const k0 = await hook<number>('m.path.viewport.pxPerM');
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.wheel(0, -400);
    await waitFor('zoomed in', async () => (await hook<number>('m.path.viewport.pxPerM')) > k0 * 1.5, 2000);
    expect(await hook<boolean>('m.path.follow')).toBe(true);
    const cx0 = await hook<number>('m.path.viewport.cx');
    await page.mouse.down();
    await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 40, { steps: 5 });
    await page.mouse.up();
    expect(await hook<boolean>('m.path.follow')).toBe(false);
    expect(await page.locator('#view-follow').getAttribute('aria-pressed')).toBe('false');
    expect(await hook<number>('m.path.viewport.cx')).toBeLessThan(cx0);
    await page.locator('#view-follow').click();
    const front = (await state()).modules[0];
    await waitFor('re-centred on the robot', async () => Math.abs((await hook<number>('m.path.viewport.cx')) - front.x) < 0.01, 2000);
    // Pinch: two fingers moving apart zoom in.
    const k1 = await hook<number>('m.path.viewport.pxPerM');
    const cdp = await page.context().newCDPSession(page);
    const mx = box.x + box.width / 2;
    const my = box.y + box.height / 2;
    const fingers = (d: number) => [
      { x: mx - d, y: my, id: 1 },
      { x: mx + d, y: my, id: 2 },
    ];
    await cdp.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: fingers(40) });
    for (const d of [60, 80, 100, 120]) await cdp.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: fingers(d) });
    await cdp.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
    await cdp.detach();
    const k2 = await hook<number>('m.path.viewport.pxPerM');
    expect(k2).toBeGreaterThan(k1 * 1.8);
    const oldest = () => hook<number>(`(() => { const r = m.models.get('${ROBOT}').traces[0]; return r.length ? r.get(0, 0) : -1; })()`);
    const before = await oldest();
    expect(before).toBeGreaterThanOrEqual(0);
    const clickedAt = await hook<number>(`m.models.get('${ROBOT}').now`);
    await page.locator('#trace-clear').click();
    await waitFor('the trace to start again after the clear', async () => (await oldest()) >= clickedAt, 3000);
  });

  it('no telemetry for 500 ms stops and forgets held input (server frozen)', async () => {
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move', async () => (await speed()) > 0.01, 5000);
    server.proc.kill('SIGSTOP');
    try {
      await waitFor('the page to stop for stale telemetry', async () => /no telemetry/.test((await page.locator('#drive-state').textContent()) ?? ''), 3000);
      expect(await hook<boolean>('m.drive.scheduler.driving')).toBe(false);
    } finally {
      server.proc.kill('SIGCONT');
    }
    await waitFor('telemetry back', () => hook<boolean>('!m.drive.isBlockedBy("stale")'), 5000);
    const frames = await hook<number>('m.framesSent()');
    // Frames the page sent during the stall's first 500 ms reach the robot late (TCP keeps
    // them); wait until its last one, the zero, has been applied, then nothing may follow.
    const last = (await hook<{ seq: number; v: number }>('m.lastSent()'))!;
    expect(last.v).toBe(0);
    await waitFor('the page\'s last frame applied', async () => {
      const lc = (await state()).last_cmd;
      return !!lc && (lc.seq === null || (lc.seq ?? 0) >= last.seq);
    }, 5000);
    await waitStill('the robot to stop');
    // The key is still held; nothing resumes by itself.
    const seen: string[] = [];
    try {
      await holdsFor('the robot still with the key held', async () => {
        const st = await state();
        seen.push(`${st.mode} v=${st.modules[0].v.toFixed(4)} cmd=${st.cmd.v} seq=${st.last_cmd?.seq} ${st.last_cmd?.source}`);
        return st.cmd.v === 0 && st.cmd.omega === 0 && Math.abs(st.modules[0].v) < 0.01;
      }, 1500);
    } catch (e) {
      console.log(seen.join('\n'), JSON.stringify(await hook('m.lastSent()')), await hook('m.framesSent()'), frames);
      throw e;
    }
    expect(await hook<number>('m.framesSent()')).toBe(frames);
    await page.keyboard.up('ArrowUp');
  });

  it('no CSP violation after all of the above', async () => {
    expect(await page.evaluate('window.__csp')).toEqual([]);
  });

  // Last: it restarts the server.
  it('the interactive API at /docs renders under its own policy, with no violation', async () => {
    // Swagger UI is not the operator page: it gets a Content-Security-Policy of its own.
    const docs = await browser.newPage();
    try {
      await docs.addInitScript(() => {
        const csp: string[] = [];
        (window as unknown as { __csp: string[] }).__csp = csp;
        document.addEventListener('securitypolicyviolation', (e) => csp.push(`${e.violatedDirective} ${e.blockedURI}`));
      });
      const response = await docs.goto(`${server.origin}/docs/`);
      expect(response?.status()).toBe(200);
      expect(response?.headers()['content-security-policy']).toContain("script-src 'self'");
      // The operations are drawn from /openapi.json by the page's own scripts.
      await docs.locator('.opblock-summary-path', { hasText: '/api/robots/{id}/estop' }).first().waitFor({ timeout: 15_000 });
      expect(await docs.locator('.opblock').count()).toBeGreaterThan(10);
      // "Try it out" reaches the API from the page (connect-src).
      await docs.locator('.opblock-summary', { hasText: '/api/health' }).first().click();
      await docs.locator('.try-out__btn').first().click();
      await docs.locator('.execute').first().click();
      await docs.locator('.live-responses-table .response-col_status', { hasText: '200' }).first().waitFor({ timeout: 10_000 });
      await docs.screenshot({ path: screenshotPath('10-api-docs') });
      expect(await docs.evaluate('window.__csp')).toEqual([]);
    } finally {
      await docs.close();
    }
  });

  it('both sockets reconnect with back-off, shown, and never drive on reconnect', async () => {
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move', async () => (await speed()) > 0.01, 5000);
    const port = new URL(server.origin).port;
    await server.stop();
    await waitFor('the page to show both links lost', async () => {
      const t = (await page.locator('#link-telemetry').textContent()) ?? '';
      const d = (await page.locator('#link-teleop').textContent()) ?? '';
      return /lost|reconnecting/.test(t) && /lost|reconnecting/.test(d);
    }, 5000);
    expect(await page.locator('#drive-state').textContent()).toMatch(/NOT DRIVING|STOPPED/);
    await page.screenshot({ path: screenshotPath('09-reconnecting') });
    server = await startServer(1, `127.0.0.1:${port}`);
    await waitFor('both links back', async () => {
      const t = (await page.locator('#link-telemetry').textContent()) ?? '';
      const d = (await page.locator('#link-teleop').textContent()) ?? '';
      return t === 'connected' && d === 'connected';
    }, 30_000, 100);
    await waitFor('telemetry flowing again', () => hook<boolean>('!m.drive.isBlockedBy("stale")'), 10_000);
    const frames = await hook<number>('m.framesSent()');
    // The key was held all along: the new connection must not drive.
    await holdsFor('the robot still after reconnecting', notDriven, 1500);
    expect(await hook<number>('m.framesSent()')).toBe(frames);
    await page.keyboard.up('ArrowUp');
    await ready();
    await page.keyboard.down('ArrowUp');
    await waitFor('the robot to move when pressed again', async () => (await speed()) > 0.01, 5000);
    await page.keyboard.up('ArrowUp');
    await waitStill('the robot to stop');
  });
});
