// The chain drawn to scale, pure geometry: from each module's pose and RobotInfo.geometry, the
// outline of each module's body and wheels and the position of each yaw joint (d1 behind the
// centre of module i), in world metres. Also the steady joint angle at the turn limit, as the
// agent computes it (exact off-axle geometry), for the joint gauges.
import type { Geometry } from './types';

export type Pt = [number, number];

export interface ModuleShape {
  body: Pt[];
  wheels: Pt[][];
  /** The body's front midpoint (a heading mark). */
  nose: Pt;
  centre: Pt;
}

/** A rectangle of length `len` (along heading) and width `wid` centred at (cx, cy) along
 * (c, s) = (cos, sin) of the heading, offset `lat` to the left. */
function rect(cx: number, cy: number, c: number, s: number, len: number, wid: number, lat = 0, lon = 0): Pt[] {
  const ox = cx + lon * c - lat * s;
  const oy = cy + lon * s + lat * c;
  const hl = len / 2;
  const hw = wid / 2;
  const corners: Pt[] = [
    [hl, hw],
    [-hl, hw],
    [-hl, -hw],
    [hl, -hw],
  ];
  return corners.map(([a, b]) => [ox + a * c - b * s, oy + a * s + b * c]);
}

/** Body length: well under the shorter of 2 d1 and 2 d2, so that neighbours leave the joint
 * free and do not overlap in a turn (RobotInfo carries no body size). */
export function bodyLength(g: Geometry): number {
  return 1.5 * Math.min(g.d1, g.d2);
}

/** Body width: between the wheels. */
export function bodyWidth(g: Geometry): number {
  return Math.max(g.w - 2 * g.r_w, g.w * 0.5);
}

export function moduleShape(x: number, y: number, theta: number, g: Geometry): ModuleShape {
  const c = Math.cos(theta);
  const s = Math.sin(theta);
  const len = bodyLength(g);
  const wheelLen = 2 * g.r_w;
  const wheelWid = 0.5 * g.r_w;
  return {
    centre: [x, y],
    body: rect(x, y, c, s, len, bodyWidth(g)),
    wheels: [rect(x, y, c, s, wheelLen, wheelWid, g.w / 2), rect(x, y, c, s, wheelLen, wheelWid, -g.w / 2)],
    nose: [x + (len / 2) * c, y + (len / 2) * s],
  };
}

/** Yaw joint i: d1 behind module i's centre along its heading. */
export function jointPosition(x: number, y: number, theta: number, g: Geometry): Pt {
  return [x - g.d1 * Math.cos(theta), y - g.d1 * Math.sin(theta)];
}

/** Exact steady-state joint angle for leader curvature k (1/m), as robot-agent's exact_rad. */
export function exactJointAngle(k: number, g: Geometry): number {
  const lagHitch = Math.atan(g.d1 * k);
  const arg = (g.d2 * k) / Math.sqrt(1 + g.d1 * g.d1 * k * k);
  return lagHitch + Math.asin(Math.max(-1, Math.min(1, arg)));
}

function followerCurvature(k: number, g: Geometry): number {
  const s = 1 + (g.d1 * g.d1 - g.d2 * g.d2) * k * k;
  return k / Math.sqrt(Math.max(s, Number.MIN_VALUE));
}

/** Each joint's steady angle when the front runs at curvature k (joint 0 first). */
export function chainJointAngles(k: number, modules: number, g: Geometry): number[] {
  const out: number[] = [];
  let kk = Math.abs(k);
  for (let i = 1; i < modules; i++) {
    out.push(exactJointAngle(kk, g));
    kk = followerCurvature(kk, g);
  }
  return out;
}

/** The largest front curvature (1/m) at which no joint's steady angle exceeds `jointMax`, as
 * robot-agent's chain_curvature_max_per_m (bisection; the angle grows with the curvature). */
export function chainCurvatureMax(jointMax: number, modules: number, g: Geometry): number {
  const worst = (k: number) => Math.max(0, ...chainJointAngles(k, modules, g));
  let lo = 0;
  let hi = 1;
  while (worst(hi) < jointMax && hi < 1e6) hi *= 2;
  for (let i = 0; i < 60; i++) {
    const mid = (lo + hi) / 2;
    if (worst(mid) < jointMax) lo = mid;
    else hi = mid;
  }
  return lo;
}

export interface TurnLimit {
  /** Largest |omega| the robot allows at this forward speed, rad/s. */
  omegaMax: number;
  /** What sets it. */
  by: 'turn limit' | 'wheel speed budget';
}

/** The turn rate the agent allows at forward speed v (its ShapingLimits::omega_max_rad_s): the
 * chain's turn limit (curvature_max * |v|) and what the outer wheel has left after v. */
export function turnLimitAt(
  v: number,
  info: { modules: number; geometry: Geometry; limits: { joint_max: number; curvature_max?: number; wheel_speed_max?: number } },
): TurnLimit {
  const g = info.geometry;
  const k = info.limits.curvature_max ?? chainCurvatureMax(info.limits.joint_max, info.modules, g);
  const byJoint = k * Math.abs(v);
  const wsm = info.limits.wheel_speed_max ?? Infinity;
  const wheelLeft = Math.max(0, wsm - Math.abs(v) / g.r_w);
  const byWheel = wheelLeft / (g.w / (2 * g.r_w));
  return byWheel < byJoint ? { omegaMax: byWheel, by: 'wheel speed budget' } : { omegaMax: byJoint, by: 'turn limit' };
}
