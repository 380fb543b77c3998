// Input mixing, pure: each source (keyboard, joystick, gamepad) gives two axes in [-1, 1]
// (fwd: forward positive; turn: left positive, as omega is counter-clockwise positive); they
// are summed and clamped, then scaled to a drive command from the robot's limits.

export interface Axes {
  fwd: number;
  turn: number;
}

export const NEUTRAL: Axes = Object.freeze({ fwd: 0, turn: 0 });

const clamp1 = (x: number) => (Number.isFinite(x) ? Math.max(-1, Math.min(1, x)) : 0);

/** A deadzone of half-width `dz` around 0, the rest rescaled so the output still spans [-1, 1]
 * without a jump at the edge of the zone. */
export function deadzone(x: number, dz: number): number {
  const v = clamp1(x);
  const a = Math.abs(v);
  if (a <= dz) return 0;
  return (Math.sign(v) * (a - dz)) / (1 - dz);
}

/** A radial deadzone for a 2-D stick: the vector's length goes through `deadzone`, its
 * direction is kept; lengths over 1 are cut to 1. */
export function radialDeadzone(x: number, y: number, dz: number): [number, number] {
  const fx = Number.isFinite(x) ? x : 0;
  const fy = Number.isFinite(y) ? y : 0;
  const len = Math.hypot(fx, fy);
  if (len <= dz || len === 0) return [0, 0];
  const scaled = deadzone(Math.min(1, len), dz);
  return [(fx / len) * scaled, (fy / len) * scaled];
}

/** Sum of every source's axes, each clamped to [-1, 1]. */
export function mix(sources: readonly Axes[]): Axes {
  let fwd = 0;
  let turn = 0;
  for (const s of sources) {
    fwd += s.fwd;
    turn += s.turn;
  }
  return { fwd: clamp1(fwd), turn: clamp1(turn) };
}

export function isNeutral(a: Axes): boolean {
  return a.fwd === 0 && a.turn === 0;
}

export interface DriveScale {
  /** Forward speed at full stick, m/s. */
  vMax: number;
  /** Turn rate at full stick, rad/s. */
  omegaMax: number;
}

/** The command asked for: full stick is `speed` (0..1) of the robot's limits. */
export function toCommand(a: Axes, scale: DriveScale, speed: number): { v: number; omega: number } {
  const s = Math.max(0, Math.min(1, Number.isFinite(speed) ? speed : 0));
  const v = a.fwd * scale.vMax * s;
  const omega = a.turn * scale.omegaMax * s;
  // -0 serialises as 0 anyway; keep exact zeros for the neutral test.
  return { v: v === 0 ? 0 : v, omega: omega === 0 ? 0 : omega };
}

/** Scale from a robot's limits: full forward is `v_max`; full turn is the tightest turn the
 * robot allows at full speed (curvature_max * v_max), else 0.5 rad/s. */
export function scaleFromLimits(limits: { v_max: number; curvature_max?: number } | undefined): DriveScale {
  const vMax = limits && limits.v_max > 0 ? limits.v_max : 0.1;
  const k = limits?.curvature_max;
  const omegaMax = k && k > 0 ? k * vMax : 0.5;
  return { vMax, omegaMax };
}
