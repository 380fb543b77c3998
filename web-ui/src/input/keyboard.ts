// Keyboard driving: arrows and WASD, hold to drive. Keys are read by physical position
// (`KeyboardEvent.code`), auto-repeat is ignored (a held key counts once), and `forget()` drops
// every held key so that nothing resumes until a key is pressed again. Space is the e-stop
// wherever it does not type (any element but a text-entry field, with or without modifiers).
// Held keys are forgotten when focus enters an element that takes the keys (a dialog's note
// field), and on any Meta (Cmd) press or release, since macOS sends no keyup for keys released
// while Cmd is down. The held-key logic is pure (KeyboardState); `attachKeyboard` wires it to
// the DOM.
import type { Axes } from './mix';

const AXES: Record<string, Axes> = {
  ArrowUp: { fwd: 1, turn: 0 },
  KeyW: { fwd: 1, turn: 0 },
  ArrowDown: { fwd: -1, turn: 0 },
  KeyS: { fwd: -1, turn: 0 },
  ArrowLeft: { fwd: 0, turn: 1 },
  KeyA: { fwd: 0, turn: 1 },
  ArrowRight: { fwd: 0, turn: -1 },
  KeyD: { fwd: 0, turn: -1 },
};

export function isDriveKey(code: string): boolean {
  return code in AXES;
}

export class KeyboardState {
  private readonly held = new Set<string>();

  /** A keydown; returns true when it changed what is held (repeats never do). */
  down(code: string, repeat: boolean): boolean {
    if (!isDriveKey(code) || repeat || this.held.has(code)) return false;
    this.held.add(code);
    return true;
  }

  /** A keyup; returns true when it released a held key. */
  up(code: string): boolean {
    return this.held.delete(code);
  }

  forget(): void {
    this.held.clear();
  }

  get active(): boolean {
    return this.held.size > 0;
  }

  axes(): Axes {
    let fwd = 0;
    let turn = 0;
    for (const code of this.held) {
      fwd += AXES[code].fwd;
      turn += AXES[code].turn;
    }
    return { fwd: Math.max(-1, Math.min(1, fwd)), turn: Math.max(-1, Math.min(1, turn)) };
  }
}

/** Whether a key event is meant for a text field (typing a note or a gain) or a select (its
 * arrows pick an option), not the robot. */
export function isTyping(target: EventTarget | null): boolean {
  if (!target || typeof (target as HTMLElement).tagName !== 'string') return false;
  if ((target as HTMLElement).tagName === 'SELECT') return true;
  if (isTextEntry(target)) return true;
  if ((target as HTMLElement).tagName === 'INPUT') {
    const type = (target as HTMLInputElement).type;
    return type !== 'range' && type !== 'checkbox' && type !== 'button' && type !== 'radio' && type !== 'submit' && type !== 'reset';
  }
  return false;
}

/** Input types in which Space types a character (not `number`: a gain field takes no space, so
 * there Space is the e-stop, as while driving with the gain just applied still focused). */
const TEXT_INPUTS = new Set(['text', 'search', 'password', 'email', 'tel', 'url']);

/** Whether Space types in this element (a text-entry field); everywhere else it is the e-stop. */
export function isTextEntry(target: EventTarget | null): boolean {
  if (!target || typeof (target as HTMLElement).tagName !== 'string') return false;
  const el = target as HTMLElement;
  if (el.tagName === 'TEXTAREA' || el.isContentEditable) return true;
  return el.tagName === 'INPUT' && TEXT_INPUTS.has((el as HTMLInputElement).type);
}

/** The Meta (Cmd, Windows) key itself. */
const isMetaKey = (e: KeyboardEvent) => e.key === 'Meta' || e.code === 'MetaLeft' || e.code === 'MetaRight' || e.code === 'OSLeft' || e.code === 'OSRight';

export interface KeyboardHooks {
  /** Held keys changed (the caller re-reads `state.axes()`). */
  changed(): void;
  /** The e-stop key (Space) was pressed. */
  estop(): void;
  /** The mark key (M) was pressed. */
  mark(): void;
  /** Whether keys may drive now (operator role, a robot picked). */
  canDrive(): boolean;
}

/** Listens on `win`; returns a function that removes the listeners. */
export function attachKeyboard(win: Window, state: KeyboardState, hooks: KeyboardHooks): () => void {
  const forgetAll = () => {
    if (!state.active) return;
    state.forget();
    hooks.changed();
  };
  const onDown = (e: KeyboardEvent) => {
    // Keys released while Cmd is down send no keyup on macOS: nothing held survives Cmd.
    if (e.metaKey || isMetaKey(e)) forgetAll();
    // The e-stop before every other rule: a modifier held, or a select, checkbox or button
    // with focus, must not swallow it. Only where Space types is it a character.
    if (e.code === 'Space') {
      if (isTextEntry(e.target)) return;
      e.preventDefault();
      if (!e.repeat) hooks.estop();
      return;
    }
    if (e.ctrlKey || e.altKey || e.metaKey) return;
    if (isTyping(e.target)) return;
    if (e.code === 'KeyM') {
      if (!e.repeat) {
        e.preventDefault();
        hooks.mark();
      }
      return;
    }
    if (!isDriveKey(e.code)) return;
    e.preventDefault();
    if (!hooks.canDrive()) return;
    if (state.down(e.code, e.repeat)) hooks.changed();
  };
  const onUp = (e: KeyboardEvent) => {
    if (e.metaKey || isMetaKey(e)) {
      forgetAll();
      return;
    }
    if (state.up(e.code)) {
      e.preventDefault();
      hooks.changed();
    }
  };
  // Focus moving into a field that takes the keys (the mark dialog opening on its note, a gain
  // being edited): the keys held no longer reach the drive, so they stop it now, as on blur,
  // rather than when they are let go (the drive loop sends its zero frame on `changed`).
  const onFocus = (e: Event) => {
    if (isTyping(e.target)) forgetAll();
  };
  win.addEventListener('keydown', onDown);
  win.addEventListener('keyup', onUp);
  win.addEventListener('focusin', onFocus);
  return () => {
    win.removeEventListener('keydown', onDown);
    win.removeEventListener('keyup', onUp);
    win.removeEventListener('focusin', onFocus);
  };
}
