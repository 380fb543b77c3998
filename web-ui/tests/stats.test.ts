import { describe, expect, it } from 'vitest';
import { percentile, RateMeter, WindowedSamples } from '../src/stats';
import { LatencyTracker } from '../src/latency';
import { Backoff } from '../src/backoff';

describe('percentile', () => {
  it('is nearest-rank', () => {
    const v = [5, 1, 4, 2, 3, 6, 7, 8, 9, 10];
    expect(percentile(v, 50)).toBe(5);
    expect(percentile(v, 95)).toBe(10);
    expect(percentile(v, 0)).toBe(1);
    expect(percentile([], 50)).toBeNaN();
  });
});

describe('WindowedSamples', () => {
  it('forgets samples older than the window', () => {
    const w = new WindowedSamples(10_000);
    w.add(0, 100);
    w.add(5_000, 1);
    w.add(9_000, 2);
    expect(w.summary(9_500).n).toBe(3);
    const s = w.summary(12_000);
    expect(s.n).toBe(2);
    expect(s.max).toBe(2);
  });
});

describe('RateMeter', () => {
  it('measures a steady 50 Hz and decays when the stream stops', () => {
    const r = new RateMeter(2000);
    for (let t = 0; t <= 4000; t += 20) r.tick(t);
    expect(r.rate(4000)).toBeCloseTo(50, 0);
    expect(r.rate(5000)).toBeLessThan(30);
    expect(r.rate(7000)).toBe(0);
  });
});

describe('LatencyTracker', () => {
  const st = (seq: number | null, rx = 1e9, ap = 1e9 + 2e6) => ({
    last_cmd: { seq, source: 'teleop', received_ns: rx, applied_ns: ap },
  });

  it('measures from sending seq to the first state echoing it', () => {
    const l = new LatencyTracker();
    l.sent(1, 100);
    l.sent(2, 140);
    expect(l.state(st(1), 112)).toBe(12);
    // The same echo again is not a second sample.
    expect(l.state(st(1), 130)).toBeUndefined();
    expect(l.state(st(2), 150)).toBe(10);
    const s = l.summary(200);
    expect(s.rtt.n).toBe(2);
    expect(s.rtt.p95).toBe(12);
    expect(s.apply.p50).toBeCloseTo(2, 6);
  });

  it('forgets frames overtaken by a later echo', () => {
    const l = new LatencyTracker();
    l.sent(1, 0);
    l.sent(2, 10);
    l.sent(3, 20);
    expect(l.state(st(2), 30)).toBe(20);
    expect(l.pendingCount).toBe(1);
    expect(l.state(st(1), 40)).toBeUndefined();
  });

  it("ignores another source's command of the same seq", () => {
    const l = new LatencyTracker();
    l.sent(5, 0);
    l.sent(6, 10);
    const api = { last_cmd: { seq: 6, source: 'api', received_ns: 1e9, applied_ns: 1e9 + 1e6 } };
    expect(l.state(api, 20)).toBeUndefined();
    expect(l.pendingCount).toBe(2);
    expect(l.state(st(5), 30)).toBe(30);
  });

  it('keeps the last 10 s only', () => {
    const l = new LatencyTracker();
    l.sent(1, 0);
    l.state(st(1), 50);
    l.sent(2, 11_000);
    l.state(st(2, 2e9, 2e9 + 1e6), 11_005);
    const s = l.summary(11_010);
    expect(s.rtt.n).toBe(1);
    expect(s.rtt.p50).toBe(5);
  });
});

describe('Backoff', () => {
  it('doubles up to the cap and starts over after a healthy connection', () => {
    const b = new Backoff({ initialMs: 500, maxMs: 4000, factor: 2, jitter: 0, healthyAfterMs: 5000 }, () => 0);
    expect([b.failed(0), b.failed(1), b.failed(2), b.failed(3), b.failed(4)]).toEqual([500, 1000, 2000, 4000, 4000]);
    b.opened(10);
    expect(b.failed(1000)).toBe(4000); // a short-lived connection does not reset
    b.opened(2000);
    expect(b.failed(8000)).toBe(500);
  });

  it('adds bounded jitter', () => {
    const b = new Backoff({ initialMs: 1000, maxMs: 10_000, factor: 2, jitter: 0.5, healthyAfterMs: 5000 }, () => 1);
    expect(b.failed(0)).toBe(1500);
  });
});
