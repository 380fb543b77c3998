// attachKeyboard on a stand-in window (an EventTarget): the DOM wiring of the keyboard.
import { describe, expect, it } from 'vitest';
import { attachKeyboard, KeyboardState } from '../src/input/keyboard';
import { linkText } from '../src/view/status';

function key(type: string, code: string, extra: Record<string, unknown> = {}) {
  const e = new Event(type, { cancelable: true });
  Object.assign(e, { code, repeat: false, ctrlKey: false, altKey: false, metaKey: false, ...extra });
  return e;
}

function rig(canDrive = true) {
  const win = new EventTarget() as unknown as Window;
  const state = new KeyboardState();
  const calls = { changed: 0, estop: 0, mark: 0 };
  const detach = attachKeyboard(win, state, {
    changed: () => calls.changed++,
    estop: () => calls.estop++,
    mark: () => calls.mark++,
    canDrive: () => canDrive,
  });
  return { win: win as unknown as EventTarget, state, calls, detach };
}

describe('keyboard wiring', () => {
  it('drives on keydown, ignores repeats, stops on keyup', () => {
    const r = rig();
    const down = key('keydown', 'ArrowUp');
    r.win.dispatchEvent(down);
    expect(down.defaultPrevented).toBe(true);
    r.win.dispatchEvent(key('keydown', 'ArrowUp', { repeat: true }));
    expect(r.calls.changed).toBe(1);
    expect(r.state.axes().fwd).toBe(1);
    r.win.dispatchEvent(key('keyup', 'ArrowUp'));
    expect(r.calls.changed).toBe(2);
    expect(r.state.active).toBe(false);
  });

  it('Space is the e-stop (once per press), M the mark', () => {
    const r = rig();
    const space = key('keydown', 'Space');
    r.win.dispatchEvent(space);
    r.win.dispatchEvent(key('keydown', 'Space', { repeat: true }));
    expect(space.defaultPrevented).toBe(true);
    expect(r.calls.estop).toBe(1);
    r.win.dispatchEvent(key('keydown', 'KeyM'));
    expect(r.calls.mark).toBe(1);
  });

  it('keys typed into a text field, or with modifiers, do not drive', () => {
    const r = rig();
    r.win.dispatchEvent(key('keydown', 'KeyW', { ctrlKey: true }));
    const typed = key('keydown', 'KeyW');
    Object.defineProperty(typed, 'target', { value: { tagName: 'INPUT', type: 'text' } });
    r.win.dispatchEvent(typed);
    const spaceTyped = key('keydown', 'Space');
    Object.defineProperty(spaceTyped, 'target', { value: { tagName: 'INPUT', type: 'text' } });
    r.win.dispatchEvent(spaceTyped);
    expect(r.calls.changed).toBe(0);
    expect(r.calls.estop).toBe(0);
  });

  it('a page that may not drive holds nothing', () => {
    const r = rig(false);
    r.win.dispatchEvent(key('keydown', 'KeyW'));
    expect(r.state.active).toBe(false);
    // Space still reaches the e-stop handler (which refuses by role itself).
    r.win.dispatchEvent(key('keydown', 'Space'));
    expect(r.calls.estop).toBe(1);
  });

  it('detaches', () => {
    const r = rig();
    r.detach();
    r.win.dispatchEvent(key('keydown', 'KeyW'));
    expect(r.state.active).toBe(false);
  });
});

describe('link state words', () => {
  it('says connected, reconnecting, lost with the retry time', () => {
    expect(linkText({ kind: 'open', since: 0 }, 0)).toEqual({ text: 'connected', cls: 'ok' });
    expect(linkText({ kind: 'connecting', attempt: 2 }, 0).text).toBe('reconnecting (try 3)');
    expect(linkText({ kind: 'waiting', retryAt: 2500, attempt: 1, why: 'x' }, 1000)).toEqual({ text: 'lost: retry in 2 s', cls: 'bad' });
    expect(linkText(undefined, 0).text).toBe('not used');
  });
});
