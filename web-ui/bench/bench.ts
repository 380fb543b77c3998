// `npm run bench`: figures for the page in headless Chromium against a real msmr-server with
// one simulated robot (50 Hz states), printed as JSON and never pass/fail:
// - frame time p50/p95 of the path view with a 30-minute trace (synthetic, 90,000 points per
//   module at 50 Hz, drawn while live states keep arriving, in follow mode, trace length 30 min);
// - main-thread busy time (CDP TaskDuration) per second over the same stretch;
// - JS heap before and after feeding 90,000 more states (30 min at 50 Hz) through the model;
// - keydown to teleop frame handed to the WebSocket, key release to zero frame;
// - first robot drawn after page load; bundle size gzipped.
import { gzipSync } from 'node:zlib';
import { readdirSync, readFileSync } from 'node:fs';
import { join } from 'node:path';
import { launchBrowser, pageHost, startServer, TOKENS, WEB_UI, waitFor } from '../e2e/harness';
import { percentile } from '../src/stats';

const ROBOT = 'sim-1';

function bundleSize() {
  const dir = join(WEB_UI, 'dist', 'assets');
  let raw = 0;
  let gz = 0;
  for (const f of readdirSync(dir)) {
    const b = readFileSync(join(dir, f));
    raw += b.length;
    gz += gzipSync(b, { level: 9 }).length;
  }
  const html = readFileSync(join(WEB_UI, 'dist', 'index.html'));
  return { raw_kb: +((raw + html.length) / 1024).toFixed(1), gzip_kb: +((gz + gzipSync(html).length) / 1024).toFixed(1) };
}

async function main() {
  const server = await startServer(1);
  const host = await pageHost(server);
  const browser = await launchBrowser();
  const out: Record<string, unknown> = { page_host: host.mode, bundle: bundleSize() };
  try {
    const ctx = await browser.newContext({ viewport: { width: 1600, height: 1000 } });
    await ctx.addInitScript(() => {
      // Record when each key event happened and when each teleop frame was handed to the socket.
      const w = window as unknown as { __keys: { down: number[]; up: number[]; frames: { t: number; v: number }[] } };
      w.__keys = { down: [], up: [], frames: [] };
      addEventListener('keydown', (e) => w.__keys.down.push(e.timeStamp), true);
      addEventListener('keyup', (e) => w.__keys.up.push(e.timeStamp), true);
      const send = WebSocket.prototype.send;
      WebSocket.prototype.send = function (this: WebSocket, data: string) {
        if (this.url.includes('/teleop') && typeof data === 'string' && data.includes('"v"')) {
          w.__keys.frames.push({ t: performance.now(), v: JSON.parse(data).v });
        }
        return send.call(this, data);
      };
    });
    const page = await ctx.newPage();
    const t0 = Date.now();
    await page.goto(`${host.base}/#token=${TOKENS.operator}`);
    await waitFor('the chain drawn', () => page.evaluate('window.msmr && window.msmr.path.firstChainAt'), 20_000, 5);
    const first = (await page.evaluate('window.msmr.path.firstChainAt')) as number;
    out.first_robot_drawn_ms = +first.toFixed(0);
    out.first_robot_drawn_wall_ms = Date.now() - t0;

    // Keydown to frame, and release to zero frame, over 10 presses.
    await waitFor('ready', () => page.evaluate('window.msmr.teleopOpen() && !window.msmr.drive.blocked'), 15_000);
    const downLat: number[] = [];
    const upLat: number[] = [];
    const downAgent: number[] = [];
    const upAgent: number[] = [];
    const agentGot = async (seq: number) =>
      waitFor('the agent to apply the frame', async () => {
        const r = await fetch(`${server.origin}/api/robots/${ROBOT}/state`, { headers: { Authorization: `Bearer ${TOKENS.operator}` } });
        const st = (await r.json()) as { last_cmd: { seq: number | null; received_ns: number } | null };
        return st.last_cmd && (st.last_cmd.seq ?? 0) >= seq ? st.last_cmd.received_ns / 1e6 : undefined;
      }, 3000, 2);
    for (let i = 0; i < 10; i++) {
      await page.evaluate('window.__keys.down = []; window.__keys.up = []; window.__keys.frames = []');
      const pressed = Date.now();
      await page.keyboard.down('ArrowUp');
      await waitFor('a frame', () => page.evaluate('window.__keys.frames.length > 0'), 2000, 5);
      const firstSeq = ((await page.evaluate('window.msmr.lastSent()')) as { seq: number }).seq;
      downAgent.push((await agentGot(firstSeq)) - pressed);
      const released = Date.now();
      await page.keyboard.up('ArrowUp');
      await waitFor('the zero frame', () => page.evaluate('window.__keys.frames.some(f => f.v === 0)'), 2000, 5);
      const zeroSeq = ((await page.evaluate('window.msmr.lastSent()')) as { seq: number }).seq;
      upAgent.push((await agentGot(zeroSeq)) - released);
      const k = (await page.evaluate('window.__keys')) as { down: number[]; up: number[]; frames: { t: number; v: number }[] };
      downLat.push(k.frames[0].t - k.down[0]);
      upLat.push(k.frames.find((f) => f.v === 0)!.t - k.up[0]);
      await waitFor('ready again', () => page.evaluate('!window.msmr.drive.scheduler.driving'), 2000, 5);
      await page.waitForTimeout(150);
    }
    out.keydown_to_frame_ms = { p50: +percentile(downLat, 50).toFixed(2), max: +Math.max(...downLat).toFixed(2) };
    out.keyup_to_zero_frame_ms = { p50: +percentile(upLat, 50).toFixed(2), max: +Math.max(...upLat).toFixed(2) };
    // From the test's key press (Playwright's input dispatch included) to the agent receiving
    // the frame, on the one machine clock.
    out.key_to_agent_received_ms = { p50: +percentile(downAgent, 50).toFixed(1), max: +Math.max(...downAgent).toFixed(1) };
    out.key_release_to_agent_zero_ms = { p50: +percentile(upAgent, 50).toFixed(1), max: +Math.max(...upAgent).toFixed(1) };

    // A 30-minute trace: 90,000 points per module (a slow lawn-mower pattern), then draw live.
    await page.selectOption('#trace-length', '1800');
    await page.evaluate(`(() => {
      const m = window.msmr.models.get('${ROBOT}');
      m.clearTraces();
      const now = m.now;
      const n = ${Number(process.env.MSMR_BENCH_TRACE_POINTS ?? 90000)};
      for (let k = 0; k < m.traces.length; k++) {
        const r = m.traces[k];
        r.clear();
        for (let i = 0; i < n; i++) {
          const t = now - 1800 + (i * 1800) / n;
          const s = i * 0.0016 - k * 0.258;
          const lane = Math.floor(s / 5);
          const along = s - lane * 5;
          const x = lane % 2 ? 5 - along : along;
          r.push(t, x, lane * 0.6 + 0.05 * Math.sin(s * 3));
        }
      }
      window.msmr.path.frameTimes.clear();
    })()`);
    const cdp = await ctx.newCDPSession(page);
    await cdp.send('Performance.enable');
    const metric = async () => {
      const m = (await cdp.send('Performance.getMetrics')) as { metrics: { name: string; value: number }[] };
      return Object.fromEntries(m.metrics.map((x) => [x.name, x.value]));
    };
    // Zoomed out so the whole 30-minute trace is on screen, in follow mode.
    await page.evaluate('window.msmr.path.viewport.pxPerM = 60; window.msmr.path.setFollow(true)');
    const m0 = await metric();
    const w0 = Date.now();
    await page.waitForTimeout(10_000);
    const m1 = await metric();
    const secs = (Date.now() - w0) / 1000;
    const frames = (await page.evaluate('Array.from(window.msmr.path.frameTimes.column(0))')) as number[];
    out.path_frame_ms_30min_trace = {
      frames: frames.length,
      per_s: +(frames.length / secs).toFixed(1),
      p50: +percentile(frames, 50).toFixed(2),
      p95: +percentile(frames, 95).toFixed(2),
      max: +Math.max(...frames).toFixed(2),
    };
    out.main_thread_busy_pct = +((100 * (m1.TaskDuration - m0.TaskDuration)) / secs).toFixed(1);
    out.script_pct = +((100 * (m1.ScriptDuration - m0.ScriptDuration)) / secs).toFixed(1);

    // Heap: feed 30 min of states at 50 Hz through the model (bounded rings) and compare.
    const heap = async () => {
      await cdp.send('HeapProfiler.collectGarbage');
      const u = (await cdp.send('Runtime.getHeapUsage')) as { usedSize: number; backingStorageSize?: number };
      return { js: u.usedSize, backing: u.backingStorageSize ?? NaN };
    };
    const h0 = await heap();
    await page.evaluate(`(() => {
      const m = window.msmr.models.get('${ROBOT}');
      const base = m.state;
      const t0 = base.stamp_ns;
      for (let i = 1; i <= 90000; i++) {
        const s = structuredClone(base);
        s.stamp_ns = t0 + i * 2e7;
        s.modules.forEach((mod, k) => { mod.x += i * 0.0016; mod.y += 0.001 * k; });
        m.ingest(s, performance.now());
      }
    })()`);
    const h1 = await heap();
    const mb = (x: number) => +(x / 2 ** 20).toFixed(2);
    out.js_heap_mb = { before: mb(h0.js), after_90000_more_states: mb(h1.js) };
    // Typed-array storage (the rings) is outside the JS heap.
    out.array_buffers_mb = { before: mb(h0.backing), after_90000_more_states: mb(h1.backing) };
    console.log(JSON.stringify(out, null, 2));
  } finally {
    await browser.close();
    await host.stop();
    await server.stop();
  }
}

main().catch((e) => {
  console.error(e);
  process.exit(1);
});
