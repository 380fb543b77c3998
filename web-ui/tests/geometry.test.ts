import { describe, expect, it } from 'vitest';
import { chainJointAngles, exactJointAngle, jointPosition, moduleShape } from '../src/chain';
import { formatLength, niceStep, Viewport } from '../src/viewport';
import { RobotModel } from '../src/robot';
import { DEFAULT_GEOMETRY as G, type RobotState } from '../src/types';

describe('chain geometry', () => {
  it('puts the joint d1 behind the centre and the wheels w apart', () => {
    const [jx, jy] = jointPosition(1, 2, Math.PI / 2, G);
    expect(jx).toBeCloseTo(1, 9);
    expect(jy).toBeCloseTo(2 - G.d1, 9);
    const m = moduleShape(0, 0, 0, G);
    const wheelY = (w: [number, number][]) => w.reduce((a, p) => a + p[1], 0) / w.length;
    expect(wheelY(m.wheels[0]) - wheelY(m.wheels[1])).toBeCloseTo(G.w, 9);
    expect(m.nose[0]).toBeGreaterThan(0);
    expect(m.body.length).toBe(4);
  });

  it('steady joint angle matches the first-order Eq. 10 for gentle turns', () => {
    const k = 0.01;
    expect(exactJointAngle(k, G)).toBeCloseTo((G.d1 + G.d2) * k, 5);
    expect(exactJointAngle(-k, G)).toBeCloseTo(-exactJointAngle(k, G), 12);
    expect(chainJointAngles(1, 3, G).length).toBe(2);
  });
});

describe('viewport', () => {
  it('maps world to screen with y up and back', () => {
    const v = new Viewport();
    v.resize(800, 600);
    v.pxPerM = 100;
    v.centreOn(1, 1);
    expect(v.toScreen(1, 1)).toEqual([400, 300]);
    expect(v.toScreen(2, 2)).toEqual([500, 200]);
    const [x, y] = v.toWorld(500, 200);
    expect(x).toBeCloseTo(2);
    expect(y).toBeCloseTo(2);
  });

  it('zooms about the pointer and pans with the drag', () => {
    const v = new Viewport();
    v.resize(800, 600);
    const before = v.toWorld(100, 100);
    v.zoomAt(100, 100, 2);
    const after = v.toWorld(100, 100);
    expect(after[0]).toBeCloseTo(before[0], 9);
    expect(after[1]).toBeCloseTo(before[1], 9);
    const w0 = v.toWorld(400, 300);
    v.pan(50, 0);
    expect(v.toWorld(450, 300)[0]).toBeCloseTo(w0[0], 9);
  });

  it('picks 1-2-5 steps', () => {
    expect(niceStep(100, 120)).toBe(1);
    expect(niceStep(100, 250)).toBe(2);
    expect(niceStep(1000, 120)).toBe(0.1);
    expect(niceStep(1000, 60)).toBeCloseTo(0.05);
    expect(formatLength(0.5)).toBe('50 cm');
    expect(formatLength(2)).toBe('2 m');
    expect(formatLength(0.005)).toBe('5 mm');
  });
});

describe('RobotModel', () => {
  const state = (t: number, x: number): RobotState => ({
    robot: 'r',
    seq: 1,
    stamp_ns: 1.7e18 + t * 1e9,
    mode: 'idle',
    modules: [
      { x, y: 0, theta: 0, v: 0, omega: 0, wheel: { right: 0, left: 0 } },
      { x: x - 0.258, y: 0, theta: 0, v: 0, omega: 0, wheel: { right: 0, left: 0 } },
    ],
    joints: [{ angle: 0.1, desired: 0.2, error: -0.1, terms: { p: 1, i: 2, d: 3, output: 6 } }],
    cmd: { v: 0, omega: 0 },
    last_cmd: null,
  });

  it('keeps a trace point per 2 mm or per second, bounded', () => {
    const m = new RobotModel('r', 100, 50);
    for (let i = 0; i < 100; i++) m.ingest(state(i * 0.02, 0), i * 20);
    // Still for 2 s: one point, plus one per second.
    expect(m.traces[0].length).toBe(2);
    for (let i = 0; i < 1000; i++) m.ingest(state(2 + i * 0.02, i * 0.01), 0);
    expect(m.traces[0].length).toBe(100);
    expect(m.traces[1].length).toBe(100);
  });

  it('keeps about 30 s of joint history', () => {
    const m = new RobotModel('r', 100, 100_000);
    for (let i = 0; i <= 60 * 50; i++) m.ingest(state(i * 0.02, 0), 0);
    const ring = m.joints[0];
    const span = ring.last(0)! - ring.get(0, 0);
    expect(span).toBeGreaterThan(29.9);
    expect(span).toBeLessThan(31.1);
    expect(ring.last(7)).toBe(6);
  });
});

import { parsePreview, Previewer } from '../src/preview';

describe('preview answers', () => {
  it('reads per-module paths', () => {
    const p = parsePreview({ modules: [[{ x: 0, y: 0 }, { x: 1, y: 0 }], [{ x: -0.3, y: 0, theta: 0 }]] });
    expect(p).toEqual([[[0, 0], [1, 0]], [[-0.3, 0]]]);
  });

  it('refuses what it does not understand', () => {
    expect(parsePreview({ modules: [[{ x: 'a', y: 0 }]] })).toBeUndefined();
    expect(parsePreview(null)).toBeUndefined();
    expect(parsePreview({ foo: 1 })).toBeUndefined();
    expect(parsePreview({ modules: [[{ x: 0, y: 0 }], []] })).toBeUndefined();
  });

  it('asks a few times a second while held, and never again after a 404', async () => {
    let calls = 0;
    const pv = new Previewer(async () => {
      calls++;
      throw Object.assign(new Error('no endpoint POST /api/robots/sim-1/preview'), { status: 404 });
    });
    pv.tick({ v: 0.1, omega: 0 }, 0);
    await new Promise((r) => setTimeout(r, 0));
    pv.tick({ v: 0.1, omega: 0 }, 1000);
    pv.tick({ v: 0.1, omega: 0 }, 2000);
    expect(calls).toBe(1);
    expect(pv.unavailable).toBe(true);
  });

  it('is rate limited', async () => {
    let calls = 0;
    const pv = new Previewer(async () => {
      calls++;
      return { modules: [[{ x: 0, y: 0 }]] };
    });
    for (let t = 0; t < 1000; t += 10) {
      pv.tick({ v: 0.1, omega: 0 }, t);
      await new Promise((r) => setTimeout(r, 0));
    }
    expect(calls).toBe(4);
    expect(pv.paths).toEqual([[[0, 0]]]);
    pv.tick(null, 1000);
    expect(pv.paths).toBeUndefined();
  });
});

import { chainCurvatureMax, turnLimitAt } from '../src/chain';

describe('turn limit', () => {
  const info = (extra: object = {}) => ({ modules: 2, geometry: G, limits: { joint_max: Math.PI / 4, ...extra } });

  it('the chain curvature limit puts the worst joint at its stop', () => {
    const k = chainCurvatureMax(Math.PI / 4, 2, G);
    expect(exactJointAngle(k, G)).toBeCloseTo(Math.PI / 4, 6);
    // Eq. 16, theta/(d1+d2), is its first-order form; with Table 1 the exact angle grows more
    // slowly than (d1+d2)k, so the exact limit is a little looser.
    expect(k).toBeGreaterThan(Math.PI / 4 / (G.d1 + G.d2));
    expect(k).toBeLessThan(1.1 * (Math.PI / 4 / (G.d1 + G.d2)));
  });

  it('grows with speed until the wheel budget runs out', () => {
    const i = info({ curvature_max: 2.52, wheel_speed_max: 5.5 });
    expect(turnLimitAt(0, i).omegaMax).toBe(0);
    const slow = turnLimitAt(0.1, i);
    expect(slow.by).toBe('turn limit');
    expect(slow.omegaMax).toBeCloseTo(0.252, 6);
    const full = turnLimitAt(5.5 * G.r_w, i);
    expect(full.by).toBe('wheel speed budget');
    expect(full.omegaMax).toBeCloseTo(0, 9);
    expect(turnLimitAt(-0.1, i).omegaMax).toBeCloseTo(0.252, 6);
  });

  it('without reported limits: the joint range and no wheel budget', () => {
    const t = turnLimitAt(0.1, info());
    expect(t.by).toBe('turn limit');
    expect(t.omegaMax).toBeCloseTo(0.1 * chainCurvatureMax(Math.PI / 4, 2, G), 9);
  });
});
