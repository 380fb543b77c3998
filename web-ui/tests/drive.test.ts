import { describe, expect, it } from 'vitest';
import { DriveController, FrameScheduler, type Cmd } from '../src/drive';

describe('FrameScheduler', () => {
  it('sends at once on press, steadily while held, a zero at once on release, then nothing', () => {
    const s = new FrameScheduler(33, 20);
    const c = { v: 0.1, omega: 0 };
    expect(s.step(c, 0)).toEqual(c);
    expect(s.step(c, 10)).toBeUndefined();
    expect(s.step(c, 33)).toEqual(c);
    expect(s.step(c, 50)).toBeUndefined();
    expect(s.step(null, 51)).toEqual({ v: 0, omega: 0 });
    expect(s.step(null, 100)).toBeUndefined();
    expect(s.step({ v: 0, omega: 0 }, 200)).toBeUndefined();
  });

  it('a change goes out sooner but never above the minimum gap', () => {
    const s = new FrameScheduler(33, 20);
    s.step({ v: 0.1, omega: 0 }, 0);
    expect(s.step({ v: 0.1, omega: 0.2 }, 10)).toBeUndefined();
    expect(s.step({ v: 0.1, omega: 0.2 }, 21)).toEqual({ v: 0.1, omega: 0.2 });
  });

  it('holds 20-50 Hz under a 10 ms tick', () => {
    const s = new FrameScheduler(33, 20);
    const times: number[] = [];
    for (let t = 0; t <= 1000; t += 10) if (s.step({ v: 0.05, omega: 0 }, t)) times.push(t);
    expect(times.length).toBeGreaterThanOrEqual(20);
    expect(times.length).toBeLessThanOrEqual(50);
    for (let i = 1; i < times.length; i++) expect(times[i] - times[i - 1]).toBeLessThanOrEqual(50);
  });
});

describe('DriveController', () => {
  function rig() {
    let now = 0;
    const sent: Cmd[] = [];
    let forgot = 0;
    const d = new DriveController({ send: (c) => (sent.push(c), true), forgetInputs: () => forgot++, now: () => now });
    return { d, sent, forgotten: () => forgot, at: (t: number) => (now = t) };
  }

  it('a stop event sends the zero and forgets held input; the press must come again', () => {
    const r = rig();
    r.d.update({ v: 0.1, omega: 0 });
    expect(r.sent).toEqual([{ v: 0.1, omega: 0 }]);
    r.at(10);
    r.d.stopAndForget('the window lost focus');
    expect(r.sent.at(-1)).toEqual({ v: 0, omega: 0 });
    expect(r.forgotten()).toBe(1);
    expect(r.d.stoppedWhy).toBe('the window lost focus');
    // The ticks go on with nothing held: nothing is sent.
    r.at(50);
    r.d.update(null);
    expect(r.sent.length).toBe(2);
    // A new press drives again and clears the message.
    r.at(60);
    r.d.update({ v: 0.1, omega: 0 });
    expect(r.sent.length).toBe(3);
    expect(r.d.stoppedWhy).toBeNull();
  });

  it('a blocker holds zero and its arrival stops and forgets', () => {
    const r = rig();
    r.d.update({ v: 0.1, omega: 0 });
    r.at(5);
    r.d.setBlocker('stale', true, 'no telemetry for 500 ms');
    expect(r.sent.at(-1)).toEqual({ v: 0, omega: 0 });
    expect(r.forgotten()).toBe(1);
    r.at(100);
    r.d.update({ v: 0.1, omega: 0 });
    expect(r.sent.length).toBe(2);
    expect(r.d.blockReasons()).toEqual(['no telemetry for 500 ms']);
    r.d.setBlocker('stale', false);
    // Cleared: nothing resumes until the next input update asks.
    expect(r.sent.length).toBe(2);
    r.at(200);
    r.d.update({ v: 0.1, omega: 0 });
    expect(r.sent.length).toBe(3);
  });

  it('stopping while idle sends nothing', () => {
    const r = rig();
    r.d.stopAndForget('blur');
    expect(r.sent).toEqual([]);
    expect(r.forgotten()).toBe(1);
    expect(r.d.stoppedWhy).toBeNull();
  });
});
