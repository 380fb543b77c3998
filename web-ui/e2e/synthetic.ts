// A synthetic session for the review page's browser tests, served by the test itself through
// Playwright's request routing (page.route): an hour of a 3-module chain at 50 Hz (180,000
// states) and the same answers the server gives for /summary, /track (min/max buckets as the
// server decimates: each bucket's first and last sample's time and pose, every other numeric
// column its minimum then its maximum) and /events. It stands in for the server only in the
// tests of a long session's speed; the other tests use the real server. A flood of events can
// be added: a fault flapping at the control rate (a sensor glitch), a `fault` and a `mode`
// event every state over a stretch, the marks and the e-stop among them. /events honours
// `kinds`, `from_ns`/`to_ns` and `offset` as the server does (eventsAnswer).
import type { SessionEvent, SessionStats, Track } from '../src/types';

export interface Synthetic {
  id: string;
  robot: string;
  startNs: number;
  rows: number;
  track(fromNs?: number, toNs?: number, maxPoints?: number): Track;
  summary: SessionStats;
  events: SessionEvent[];
}

const SPACING = 0.26;

/** A fault flapping every state from `fromS` to `toS` (session seconds). */
export interface Flood {
  fromS: number;
  toS: number;
}

/** A `fault` and a `mode` event at every state of the flood's stretch, in time order. */
function floodEvents(t: Float64Array, rateHz: number, flood: Flood): SessionEvent[] {
  const out: SessionEvent[] = [];
  const last = Math.min(t.length - 1, Math.round(flood.toS * rateHz));
  for (let i = Math.round(flood.fromS * rateHz); i < last; i++) {
    const into = i % 2 === 0;
    out.push({ t_ns: t[i], stamp_ns: t[i], kind: 'fault', detail: into ? 'joint 1 encoder: no reading' : 'joint 1 encoder: reading again' });
    out.push({ t_ns: t[i], stamp_ns: t[i], kind: 'mode', detail: into ? 'teleop -> fault' : 'fault -> teleop' });
  }
  return out;
}

/** GET /api/sessions/{id}/events as docs/interface.md says it answers: `kinds`
 * (comma-separated; absent, or naming none, every kind) keeps only the events of those kinds,
 * `from_ns` and `to_ns` (log time, ns, both ends included; default the whole session) only
 * those in that window, `offset` (default 0) leaves out the first of those; in the file's
 * order. The window's ends are compared as integers (BigInt: a log time is past 2^53). */
export function eventsAnswer(events: readonly SessionEvent[], params: URLSearchParams): SessionEvent[] {
  const named = (params.get('kinds') ?? '')
    .split(',')
    .map((k) => k.trim())
    .filter((k) => k);
  const kinds = named.length ? new Set(named) : undefined;
  const offset = params.has('offset') ? Number(params.get('offset')) : 0;
  if (!Number.isInteger(offset) || offset < 0) throw new Error(`a malformed offset: ${params.get('offset')}`);
  const end = (k: string): bigint | undefined => {
    const v = params.get(k);
    if (v === null) return undefined;
    if (!/^-?\d+$/.test(v)) throw new Error(`a malformed ${k}: ${v}`);
    return BigInt(v);
  };
  const from = end('from_ns');
  const to = end('to_ns');
  const inWindow = (e: SessionEvent) => {
    if (from === undefined && to === undefined) return true;
    const t = BigInt(e.t_ns);
    return (from === undefined || t >= from) && (to === undefined || t <= to);
  };
  const of = events.filter((e) => (!kinds || kinds.has(e.kind)) && inWindow(e));
  return of.slice(offset);
}

/** Events of a kind, for the summary's counts. */
const countOf = (events: SessionEvent[], kind: string) => events.filter((e) => e.kind === kind).length;

export function syntheticSession(durationS = 3600, rateHz = 50, modules = 3, flood?: Flood): Synthetic {
  const robot = 'syn-1';
  const id = `${robot}-20260101T000000Z`;
  const startNs = 1_767_225_600_000_000_000; // 2026-01-01T00:00:00Z
  const n = Math.round(durationS * rateHz);
  const dtNs = 1e9 / rateHz;
  const t = new Float64Array(n);
  const xs = Array.from({ length: modules }, () => new Float64Array(n));
  const ys = Array.from({ length: modules }, () => new Float64Array(n));
  const th = Array.from({ length: modules }, () => new Float64Array(n));
  const ja = Array.from({ length: modules - 1 }, () => new Float64Array(n));
  const jd = Array.from({ length: modules - 1 }, () => new Float64Array(n));
  const je = Array.from({ length: modules - 1 }, () => new Float64Array(n));
  const v = new Float64Array(n);
  const w = new Float64Array(n);
  const wheel = Array.from({ length: modules }, () => new Float64Array(n));
  const source: (string | null)[] = new Array(n);
  const mode: string[] = new Array(n);
  // A path y = A sin(s / L), travelled at 0.08 m/s, teleop and api in turns of 5 min.
  const A = 1.5;
  const L = 2.5;
  const path = (s: number) => ({ x: s, y: A * Math.sin(s / L), h: Math.atan2((A / L) * Math.cos(s / L), 1) });
  for (let i = 0; i < n; i++) {
    const ts = i / rateHz;
    t[i] = startNs + i * dtNs;
    const s = 0.08 * ts;
    for (let m = 0; m < modules; m++) {
      const p = path(s - m * SPACING);
      xs[m][i] = p.x;
      ys[m][i] = p.y;
      th[m][i] = p.h;
      wheel[m][i] = 0.08 / 0.0508 + 0.3 * Math.sin(ts / 3 + m);
    }
    for (let j = 0; j < modules - 1; j++) {
      const a = th[j][i] - th[j + 1][i];
      ja[j][i] = a;
      jd[j][i] = a * 1.05;
      // A spike of 0.2 rad for one state every 10 min: the min/max buckets must keep it.
      je[j][i] = a * 0.05 + (i % 30000 === 15000 ? 0.2 : 0);
    }
    v[i] = 0.08;
    w[i] = 0.08 * ((A / (L * L)) * -Math.sin(s / L));
    source[i] = Math.floor(ts / 300) % 2 === 0 ? 'teleop' : 'api';
    mode[i] = source[i]!;
  }
  const endNs = startNs + (n - 1) * dtNs;
  const track = (fromNs = startNs, toNs = endNs, maxPoints = 2000): Track => {
    const mp = Math.min(20_000, Math.max(2, maxPoints));
    let a = 0;
    while (a < n && t[a] < fromNs) a++;
    let b = a;
    while (b < n && t[b] <= toNs) b++;
    const count = b - a;
    const rowsIdx: number[] = [];
    const minMax: ('min' | 'max' | 'raw')[] = [];
    const groups: [number, number][] = [];
    let decimated = false;
    if (count <= mp) {
      for (let i = a; i < b; i++) {
        rowsIdx.push(i);
        minMax.push('raw');
        groups.push([i, i + 1]);
      }
    } else {
      decimated = true;
      const buckets = Math.floor(mp / 2);
      const width = (toNs - fromNs) / buckets;
      let i = a;
      for (let k = 0; k < buckets && i < b; k++) {
        const end = k === buckets - 1 ? toNs + 1 : fromNs + (k + 1) * width;
        const first = i;
        while (i < b && t[i] < end) i++;
        if (i === first) continue;
        rowsIdx.push(first, i - 1);
        minMax.push('min', 'max');
        groups.push([first, i], [first, i]);
      }
    }
    const col = (c: ArrayLike<number>) =>
      rowsIdx.map((r, k) => {
        const [g0, g1] = groups[k];
        if (minMax[k] === 'raw') return c[r];
        let best = c[g0];
        for (let q = g0 + 1; q < g1; q++) best = minMax[k] === 'min' ? Math.min(best, c[q]) : Math.max(best, c[q]);
        return best;
      });
    const pose = (c: ArrayLike<number>) => rowsIdx.map((r) => c[r]);
    return {
      robot,
      modules,
      joints: modules - 1,
      start_ns: startNs,
      end_ns: endNs,
      from_ns: fromNs,
      to_ns: toNs,
      decimated,
      t_ns: rowsIdx.map((r) => t[r]),
      mode: rowsIdx.map((r) => mode[r]),
      x: xs.map(pose),
      y: ys.map(pose),
      theta: th.map(pose),
      joint_angle: ja.map(col),
      joint_desired: jd.map(col),
      joint_error: je.map(col),
      cmd_v: col(v),
      cmd_omega: col(w),
      asked_v: col(v),
      asked_omega: col(w),
      source: rowsIdx.map((r) => source[r]),
      wheel_right: wheel.map(col),
      wheel_left: wheel.map(col),
      wheel_cmd_right: wheel.map(col),
      wheel_cmd_left: wheel.map(col),
    };
  };
  const markAt = (s: number, note: string): SessionEvent => {
    const i = Math.round(s * rateHz);
    return { t_ns: t[i], stamp_ns: t[i], kind: 'mark', detail: note, pose: { x: xs[0][i], y: ys[0][i], theta: th[0][i] } };
  };
  const base: SessionEvent[] = [
    { t_ns: t[0], stamp_ns: t[0], kind: 'mode', detail: 'idle -> teleop' },
    markAt(600, 'weld seam A'),
    { t_ns: t[Math.round(1800 * rateHz)], kind: 'estop', detail: 'by operator' },
    markAt(2400, 'pitting'),
  ];
  // In time order, as the server sends them (a sort is stable: an event of the flood at a
  // mark's time comes after the mark).
  const events = flood ? base.concat(floodEvents(t, rateHz, flood)).sort((a, b) => a.t_ns - b.t_ns) : base;
  const summary: SessionStats = {
    id,
    robot,
    finished: true,
    recording: false,
    messages: n,
    start_ns: startNs,
    end_ns: endNs,
    duration_s: durationS,
    states: n,
    states_undecoded: 0,
    state_rate_hz: rateHz,
    front_distance_m: 0.08 * durationS,
    front_displacement_m: 0.08 * durationS,
    mode_s: { teleop: durationS / 2, api: durationS / 2 },
    joint_max_rad: 0.5,
    joint_error_rms_rad: 0.01,
    joints: Array.from({ length: modules - 1 }, () => ({ max_rad: 0.5, error_rms_rad: 0.01, error_max_abs_rad: 0.2 })),
    rear_xtrack_max_m: 0.02,
    rear_xtrack_mean_m: 0.005,
    commands: { teleop: 1000, api: 1000 },
    events: { estop: 1, fault: countOf(events, 'fault'), mark: 2, mode: countOf(events, 'mode'), lease: 0 },
    estops: 1,
    faults: 0,
    watchdog_stops: 0,
    marks: 2,
  };
  return { id, robot, startNs, rows: n, track, summary, events };
}
