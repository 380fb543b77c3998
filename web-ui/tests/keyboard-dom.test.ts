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

  it('Space e-stops from a select, a checkbox, a button or a gain field, and with any modifier', () => {
    const r = rig();
    const targets = [
      { tagName: 'SELECT' },
      { tagName: 'INPUT', type: 'checkbox' },
      { tagName: 'BUTTON' },
      { tagName: 'INPUT', type: 'range' },
      // A number field takes no space: focus left in Kp after Enter must not eat the e-stop.
      { tagName: 'INPUT', type: 'number' },
    ];
    for (const target of targets) {
      const e = key('keydown', 'Space');
      Object.defineProperty(e, 'target', { value: target });
      r.win.dispatchEvent(e);
      // The select would open, the button would click: neither may take the press.
      expect(e.defaultPrevented).toBe(true);
    }
    for (const mod of ['ctrlKey', 'altKey', 'metaKey']) r.win.dispatchEvent(key('keydown', 'Space', { [mod]: true }));
    expect(r.calls.estop).toBe(targets.length + 3);
  });

  it('Space types in text-entry fields', () => {
    const r = rig();
    const fields = [
      { tagName: 'INPUT', type: 'text' },
      { tagName: 'INPUT', type: 'search' },
      { tagName: 'INPUT', type: 'password' },
      { tagName: 'TEXTAREA' },
      { tagName: 'DIV', isContentEditable: true },
    ];
    for (const target of fields) {
      const e = key('keydown', 'Space', { ctrlKey: target.tagName === 'TEXTAREA' });
      Object.defineProperty(e, 'target', { value: target });
      r.win.dispatchEvent(e);
      expect(e.defaultPrevented).toBe(false);
    }
    expect(r.calls.estop).toBe(0);
  });

  it('focus entering a text field (a dialog opening on its note) forgets held keys', () => {
    const r = rig();
    r.win.dispatchEvent(key('keydown', 'ArrowUp'));
    expect(r.state.active).toBe(true);
    // Focus on a button or the canvas leaves the keys held.
    const onButton = new Event('focusin');
    Object.defineProperty(onButton, 'target', { value: { tagName: 'BUTTON' } });
    r.win.dispatchEvent(onButton);
    expect(r.state.active).toBe(true);
    const changed = r.calls.changed;
    const onNote = new Event('focusin');
    Object.defineProperty(onNote, 'target', { value: { tagName: 'INPUT', type: 'text' } });
    r.win.dispatchEvent(onNote);
    expect(r.state.active).toBe(false);
    // The caller re-reads the axes: the drive loop sends its zero frame.
    expect(r.calls.changed).toBe(changed + 1);
    // Its auto-repeat does not bring it back.
    r.win.dispatchEvent(key('keydown', 'ArrowUp', { repeat: true }));
    expect(r.state.active).toBe(false);
  });

  it('a Meta (Cmd) press or release forgets held keys (macOS sends no keyup under Cmd)', () => {
    const r = rig();
    r.win.dispatchEvent(key('keydown', 'ArrowUp'));
    r.win.dispatchEvent(key('keydown', 'MetaLeft', { key: 'Meta', metaKey: true }));
    expect(r.state.active).toBe(false);
    const changed = r.calls.changed;
    r.win.dispatchEvent(key('keydown', 'KeyW'));
    expect(r.state.active).toBe(true);
    // The release of Cmd alone (its keyup has metaKey false).
    r.win.dispatchEvent(key('keyup', 'MetaRight', { key: 'Meta' }));
    expect(r.state.active).toBe(false);
    expect(r.calls.changed).toBe(changed + 2);
    // A key pressed with Cmd down is not held at all.
    r.win.dispatchEvent(key('keydown', 'ArrowLeft', { metaKey: true }));
    expect(r.state.active).toBe(false);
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
