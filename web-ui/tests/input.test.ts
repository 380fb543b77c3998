import { describe, expect, it } from 'vitest';
import { deadzone, mix, radialDeadzone, scaleFromLimits, toCommand } from '../src/input/mix';
import { KeyboardState, isTyping } from '../src/input/keyboard';
import { clampToCircle, joystickAxes } from '../src/input/joystick';
import { GamepadDriver, stickAxes, type PadSnapshot } from '../src/input/gamepad';

describe('deadzones', () => {
  it('zeroes the middle and rescales without a jump', () => {
    expect(deadzone(0.1, 0.15)).toBe(0);
    expect(deadzone(-0.15, 0.15)).toBe(0);
    expect(deadzone(1, 0.15)).toBe(1);
    expect(deadzone(-1, 0.15)).toBe(-1);
    expect(deadzone(0.575, 0.15)).toBeCloseTo(0.5, 9);
    expect(deadzone(0.1500001, 0.15)).toBeLessThan(1e-5);
    expect(deadzone(5, 0.1)).toBe(1);
    expect(deadzone(NaN, 0.1)).toBe(0);
  });

  it('radial deadzone keeps the direction', () => {
    expect(radialDeadzone(0.05, 0.05, 0.12)).toEqual([0, 0]);
    const [x, y] = radialDeadzone(3, 4, 0.1);
    expect(Math.hypot(x, y)).toBeCloseTo(1, 9);
    expect(x / y).toBeCloseTo(0.75, 9);
  });
});

describe('mixing', () => {
  it('sums and clamps the sources', () => {
    expect(mix([{ fwd: 1, turn: 0 }, { fwd: 0.5, turn: -0.25 }])).toEqual({ fwd: 1, turn: -0.25 });
    expect(mix([{ fwd: 1, turn: 0 }, { fwd: -1, turn: 0 }])).toEqual({ fwd: 0, turn: 0 });
    expect(mix([])).toEqual({ fwd: 0, turn: 0 });
  });

  it('scales to the robot limits and the speed setting', () => {
    const scale = scaleFromLimits({ v_max: 0.2, curvature_max: 2 });
    expect(scale).toEqual({ vMax: 0.2, omegaMax: 0.4 });
    expect(toCommand({ fwd: 1, turn: -1 }, scale, 0.5)).toEqual({ v: 0.1, omega: -0.2 });
    expect(toCommand({ fwd: 0, turn: 0 }, scale, 1)).toEqual({ v: 0, omega: 0 });
    expect(toCommand({ fwd: 1, turn: 0 }, scale, 7).v).toBeCloseTo(0.2);
    expect(scaleFromLimits(undefined).vMax).toBeGreaterThan(0);
  });
});

describe('keyboard', () => {
  it('holds arrows and WASD, ignores auto-repeat and other keys', () => {
    const k = new KeyboardState();
    expect(k.down('ArrowUp', false)).toBe(true);
    expect(k.down('ArrowUp', true)).toBe(false);
    expect(k.down('KeyQ', false)).toBe(false);
    expect(k.axes()).toEqual({ fwd: 1, turn: 0 });
    expect(k.down('KeyA', false)).toBe(true);
    expect(k.axes()).toEqual({ fwd: 1, turn: 1 });
    expect(k.up('ArrowUp')).toBe(true);
    expect(k.axes()).toEqual({ fwd: 0, turn: 1 });
  });

  it('a repeat after forget does not resume driving', () => {
    const k = new KeyboardState();
    k.down('KeyW', false);
    k.forget();
    expect(k.active).toBe(false);
    expect(k.down('KeyW', true)).toBe(false);
    expect(k.axes()).toEqual({ fwd: 0, turn: 0 });
    expect(k.down('KeyW', false)).toBe(true);
  });

  it('opposite keys cancel', () => {
    const k = new KeyboardState();
    k.down('ArrowUp', false);
    k.down('KeyS', false);
    expect(k.axes().fwd).toBe(0);
  });

  it('knows a text field from a slider', () => {
    expect(isTyping({ tagName: 'INPUT', type: 'text' } as unknown as EventTarget)).toBe(true);
    expect(isTyping({ tagName: 'INPUT', type: 'range' } as unknown as EventTarget)).toBe(false);
    expect(isTyping({ tagName: 'DIV', isContentEditable: false } as unknown as EventTarget)).toBe(false);
    expect(isTyping(null)).toBe(false);
  });
});

describe('joystick', () => {
  it('up is forward, left is a left turn, with a deadzone', () => {
    const a = joystickAxes(0, -100, 100);
    expect(a.fwd).toBeCloseTo(1);
    expect(a.turn).toBe(0);
    const b = joystickAxes(-100, 0, 100);
    expect(b.turn).toBeCloseTo(1);
    expect(joystickAxes(5, 5, 100)).toEqual({ fwd: 0, turn: 0 });
    expect(joystickAxes(0, 500, 100).fwd).toBeCloseTo(-1);
    expect(clampToCircle(300, 400, 100)).toEqual([60, 80]);
  });
});

describe('gamepad deadman', () => {
  const pad = (deadman: boolean, y = -1, estop = false, index = 0): PadSnapshot => ({
    index,
    id: 'pad',
    connected: true,
    axes: [0, y, 0, 0],
    buttons: Array.from({ length: 16 }, (_, i) => ({ pressed: (i === 4 && deadman) || (i === 1 && estop) })),
  });

  it('does not drive without the deadman', () => {
    const g = new GamepadDriver();
    const r = g.read([pad(false)]);
    expect(r.live).toBe(false);
    expect(r.axes).toEqual({ fwd: 0, turn: 0 });
  });

  it('drives with the deadman, once it was seen released', () => {
    const g = new GamepadDriver();
    // Deadman already down when the pad appears: does not count.
    expect(g.read([pad(true)]).live).toBe(false);
    expect(g.read([pad(false)]).live).toBe(false);
    const r = g.read([pad(true)]);
    expect(r.live).toBe(true);
    expect(r.axes.fwd).toBeCloseTo(1);
  });

  it('after forget the deadman must be pressed again', () => {
    const g = new GamepadDriver();
    g.read([pad(false)]);
    expect(g.read([pad(true)]).live).toBe(true);
    g.forget();
    expect(g.read([pad(true)]).live).toBe(false);
    g.read([pad(false)]);
    expect(g.read([pad(true)]).live).toBe(true);
  });

  it('reports a disconnect once and stops', () => {
    const g = new GamepadDriver();
    g.read([pad(false)]);
    g.read([pad(true)]);
    const r = g.read([null]);
    expect(r.disconnected).toBe(true);
    expect(r.live).toBe(false);
    expect(g.read([]).disconnected).toBe(false);
  });

  it('the e-stop button fires on its press edge only', () => {
    const g = new GamepadDriver();
    g.read([pad(false)]);
    expect(g.read([pad(false, 0, true)]).estop).toBe(true);
    expect(g.read([pad(false, 0, true)]).estop).toBe(false);
  });

  it('a B press that wakes a sleeping pad is an e-stop', () => {
    // Browsers show a pad only after a press: that press may be B.
    const g = new GamepadDriver();
    expect(g.read([pad(false, 0, true)]).estop).toBe(true);
    expect(g.read([pad(false, 0, true)]).estop).toBe(false);
    // Unplugged and back with B down: an e-stop again.
    g.read([null]);
    expect(g.read([pad(false, 0, true, 1)]).estop).toBe(true);
  });

  it('stick deadzone', () => {
    expect(stickAxes([0.05, -0.1])).toEqual({ fwd: 0, turn: 0 });
    expect(stickAxes([-1, 0]).turn).toBeCloseTo(1);
  });
});
