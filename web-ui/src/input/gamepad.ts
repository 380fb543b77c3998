// Gamepad driving with a deadman button (Gamepad API, "standard" mapping): nothing moves
// unless the deadman (LB, button 4) is held. Left stick: forward/back (Y) and turn (X); button
// B (1) is an e-stop on its press edge, and a B already down when a pad appears counts as
// pressed. After `forget()` or a (re)connection the deadman must be seen released before it
// counts again, so a pad whose button is still down never resumes by itself. Pure logic in
// GamepadDriver (fed snapshots); `pollGamepad` reads navigator.getGamepads().
import { deadzone, type Axes, NEUTRAL } from './mix';

export const DEADMAN_BUTTON = 4;
export const ESTOP_BUTTON = 1;
export const STICK_DEADZONE = 0.15;

/** The parts of a Gamepad read here (a real Gamepad fits; tests pass plain objects). */
export interface PadSnapshot {
  index: number;
  id: string;
  connected: boolean;
  axes: readonly number[];
  buttons: readonly { pressed: boolean; value?: number }[];
}

export interface PadReading {
  /** Whether the pad may drive now. */
  live: boolean;
  axes: Axes;
  deadmanHeld: boolean;
  /** The e-stop button went down in this reading. */
  estop: boolean;
  /** Why it does not drive, for the page. */
  why: string;
}

export class GamepadDriver {
  private padIndex: number | undefined;
  /** The deadman was seen up since the last forget/connect. */
  private cleared = false;
  /** B was down at the last reading. False on a new pad: browsers show a pad only after a
   * press, and the press that wakes it may be B; a spurious e-stop is the safe side. */
  private estopWasDown = false;
  id = '';

  get connected(): boolean {
    return this.padIndex !== undefined;
  }

  /** Drops whatever is held: the deadman must be released and pressed again. */
  forget(): void {
    this.cleared = false;
  }

  /** One reading from the pads present now (`null` entries as the API gives them). Returns
   * `disconnected: true` once when the pad in use went away. */
  read(pads: readonly (PadSnapshot | null)[]): PadReading & { disconnected: boolean } {
    let pad = this.padIndex === undefined ? undefined : pads.find((p) => p && p.index === this.padIndex && p.connected);
    let disconnected = false;
    if (!pad && this.padIndex !== undefined) {
      this.padIndex = undefined;
      this.id = '';
      this.cleared = false;
      disconnected = true;
    }
    if (!pad) {
      pad = pads.find((p): p is PadSnapshot => !!p && p.connected) ?? undefined;
      if (pad) {
        this.padIndex = pad.index;
        this.id = pad.id;
        this.cleared = false;
        this.estopWasDown = false;
      }
    }
    if (!pad) return { live: false, axes: NEUTRAL, deadmanHeld: false, estop: false, why: 'no gamepad', disconnected };
    const deadmanHeld = !!pad.buttons[DEADMAN_BUTTON]?.pressed;
    const estopDown = !!pad.buttons[ESTOP_BUTTON]?.pressed;
    const estop = estopDown && !this.estopWasDown;
    this.estopWasDown = estopDown;
    if (!deadmanHeld) this.cleared = true;
    const axes = stickAxes(pad.axes);
    if (!deadmanHeld) return { live: false, axes: NEUTRAL, deadmanHeld, estop, why: 'hold LB (deadman) to drive', disconnected };
    if (!this.cleared) return { live: false, axes: NEUTRAL, deadmanHeld, estop, why: 'release LB, then press it again', disconnected };
    return { live: true, axes, deadmanHeld, estop, why: '', disconnected };
  }
}

/** Left stick to axes: up (negative Y) is forward, left (negative X) is turning left. */
export function stickAxes(axes: readonly number[]): Axes {
  const x = deadzone(axes[0] ?? 0, STICK_DEADZONE);
  const y = deadzone(axes[1] ?? 0, STICK_DEADZONE);
  return { fwd: y === 0 ? 0 : -y, turn: x === 0 ? 0 : -x };
}

/** The pads the browser sees now (empty where the API is missing). */
export function pollGamepads(nav: Navigator = navigator): (PadSnapshot | null)[] {
  try {
    return typeof nav.getGamepads === 'function' ? Array.from(nav.getGamepads()) : [];
  } catch {
    return [];
  }
}
