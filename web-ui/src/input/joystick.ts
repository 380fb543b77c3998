// The on-screen joystick (mouse, touch, pen) on pointer events: the pointer is captured on
// press (setPointerCapture) so a drag off the pad keeps driving; pointerup, pointercancel and
// lostpointercapture all count as release. The offset-to-axes mapping is pure
// (`joystickAxes`); `Joystick` wires it to an element.
import { radialDeadzone, type Axes, NEUTRAL } from './mix';

export const JOYSTICK_DEADZONE = 0.12;

/** Axes for a knob offset (dx right, dy down, px) on a pad of `radius` px: up is forward, left
 * is turning left; the offset is limited to the pad's circle; a radial deadzone in the middle. */
export function joystickAxes(dx: number, dy: number, radius: number, dz = JOYSTICK_DEADZONE): Axes {
  if (!(radius > 0)) return NEUTRAL;
  const [x, y] = radialDeadzone(dx / radius, dy / radius, dz);
  return { fwd: y === 0 ? 0 : -y, turn: x === 0 ? 0 : -x };
}

/** Knob offset limited to the pad's circle. */
export function clampToCircle(dx: number, dy: number, radius: number): [number, number] {
  const len = Math.hypot(dx, dy);
  if (len <= radius || len === 0) return [dx, dy];
  return [(dx / len) * radius, (dy / len) * radius];
}

export class Joystick {
  private pointerId: number | undefined;
  private axesNow: Axes = NEUTRAL;
  private enabled = true;

  constructor(
    private readonly pad: HTMLElement,
    private readonly knob: HTMLElement,
    private readonly onChange: () => void,
  ) {
    pad.addEventListener('pointerdown', this.down);
    pad.addEventListener('pointermove', this.move);
    pad.addEventListener('pointerup', this.release);
    pad.addEventListener('pointercancel', this.release);
    pad.addEventListener('lostpointercapture', this.release);
    // A touch must not scroll or zoom the page instead.
    pad.addEventListener('touchstart', (e) => e.preventDefault(), { passive: false });
  }

  get axes(): Axes {
    return this.axesNow;
  }

  get active(): boolean {
    return this.pointerId !== undefined;
  }

  setEnabled(on: boolean): void {
    this.enabled = on;
    if (!on) this.forget();
  }

  /** Drops the held pointer: nothing drives until the pad is pressed again. */
  forget(): void {
    const id = this.pointerId;
    this.pointerId = undefined;
    if (id !== undefined && this.pad.hasPointerCapture?.(id)) this.pad.releasePointerCapture(id);
    this.set(0, 0, false);
  }

  private readonly down = (e: PointerEvent) => {
    if (!this.enabled || this.pointerId !== undefined) return;
    if (e.pointerType === 'mouse' && e.button !== 0) return;
    e.preventDefault();
    this.pointerId = e.pointerId;
    this.pad.setPointerCapture(e.pointerId);
    this.fromEvent(e);
  };

  private readonly move = (e: PointerEvent) => {
    if (e.pointerId !== this.pointerId) return;
    this.fromEvent(e);
  };

  private readonly release = (e: PointerEvent) => {
    if (e.pointerId !== this.pointerId) return;
    this.pointerId = undefined;
    this.set(0, 0, true);
  };

  private fromEvent(e: PointerEvent): void {
    const r = this.pad.getBoundingClientRect();
    const radius = Math.min(r.width, r.height) / 2;
    this.set(e.clientX - (r.left + r.width / 2), e.clientY - (r.top + r.height / 2), true, radius);
  }

  private set(dx: number, dy: number, notify: boolean, radius = 1): void {
    const [cx, cy] = clampToCircle(dx, dy, radius);
    this.knob.style.transform = `translate(${cx}px, ${cy}px)`;
    const next = dx === 0 && dy === 0 ? NEUTRAL : joystickAxes(dx, dy, radius);
    this.pad.classList.toggle('held', this.pointerId !== undefined);
    if (next.fwd !== this.axesNow.fwd || next.turn !== this.axesNow.turn) {
      this.axesNow = next;
      if (notify) this.onChange();
    } else if (notify && this.pointerId === undefined) {
      this.onChange();
    }
  }
}
