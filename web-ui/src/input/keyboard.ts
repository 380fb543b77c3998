// Keyboard driving: arrows and WASD, hold to drive. Keys are read by physical position
// (`KeyboardEvent.code`), auto-repeat is ignored (a held key counts once), and `forget()` drops
// every held key so that nothing resumes until a key is pressed again. The held-key logic is
// pure (KeyboardState); `attachKeyboard` wires it to the DOM.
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

/** Whether a key event is meant for a text field (typing a note or a gain), not the robot. */
export function isTyping(target: EventTarget | null): boolean {
  if (!target || typeof (target as HTMLElement).tagName !== 'string') return false;
  const el = target as HTMLElement;
  const tag = el.tagName;
  if (tag === 'TEXTAREA' || tag === 'SELECT' || el.isContentEditable) return true;
  if (tag === 'INPUT') {
    const type = (el as HTMLInputElement).type;
    return type !== 'range' && type !== 'checkbox' && type !== 'button' && type !== 'radio';
  }
  return false;
}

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
  const onDown = (e: KeyboardEvent) => {
    if (e.ctrlKey || e.altKey || e.metaKey) return;
    if (isTyping(e.target)) return;
    if (e.code === 'Space') {
      e.preventDefault();
      if (!e.repeat) hooks.estop();
      return;
    }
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
    if (state.up(e.code)) {
      e.preventDefault();
      hooks.changed();
    }
  };
  win.addEventListener('keydown', onDown);
  win.addEventListener('keyup', onUp);
  return () => {
    win.removeEventListener('keydown', onDown);
    win.removeEventListener('keyup', onUp);
  };
}
