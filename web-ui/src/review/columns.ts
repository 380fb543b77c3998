// The review page's pure column logic over a session track (GET /api/sessions/{id}/track): time
// to row lookups, the pose at any time (interpolated between real samples), splicing a
// full-resolution window into the decimated overview, runs of a string column (the command
// source bands), the bucket arithmetic of the server's min/max decimation, the window fetched
// ahead of the playhead during playback, and what a session still recording wrote since it was
// read (its tail, appended). No DOM.
import type { Track } from '../types';

/** Columns that carry one value per row (not per module or joint). */
const ROW_COLUMNS = ['t_ns', 'mode', 'cmd_v', 'cmd_omega', 'asked_v', 'asked_omega', 'source'] as const;
/** Columns that carry one array per module or per joint. */
const NESTED_COLUMNS = [
  'x',
  'y',
  'theta',
  'joint_angle',
  'joint_desired',
  'joint_error',
  'wheel',
  'wheel_right',
  'wheel_left',
  'wheel_cmd_right',
  'wheel_cmd_left',
] as const;

/** Each module's right wheel speed column, whichever name the server gave it. */
export function wheelRight(t: Pick<Track, 'wheel' | 'wheel_right'>): (number | null)[][] {
  return t.wheel_right ?? t.wheel ?? [];
}

/** The track's rows; 0 for an empty or malformed track. */
export function rowCount(t: Pick<Track, 't_ns'>): number {
  return Array.isArray(t.t_ns) ? t.t_ns.length : 0;
}

/** Index of the first element >= v in the non-decreasing array `a` (a.length when none). */
export function lowerBound(a: ArrayLike<number>, v: number): number {
  let lo = 0;
  let hi = a.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (a[mid] < v) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

/** Index of the last element <= v in the non-decreasing array `a`; -1 when v is before it all. */
export function indexAtOrBefore(a: ArrayLike<number>, v: number): number {
  let lo = 0;
  let hi = a.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (a[mid] <= v) lo = mid + 1;
    else hi = mid;
  }
  return lo - 1;
}

/** The row nearest in time to v (0 for an empty array gives -1). */
export function nearestIndex(a: ArrayLike<number>, v: number): number {
  if (a.length === 0) return -1;
  const i = indexAtOrBefore(a, v);
  if (i < 0) return 0;
  if (i >= a.length - 1) return a.length - 1;
  return v - a[i] <= a[i + 1] - v ? i : i + 1;
}

/** The row strictly after (dir 1) or before (dir -1) time v, clamped to the ends; -1 if empty. */
export function stepIndex(a: ArrayLike<number>, v: number, dir: 1 | -1): number {
  if (a.length === 0) return -1;
  if (dir > 0) {
    let i = indexAtOrBefore(a, v) + 1;
    while (i < a.length - 1 && a[i] <= v) i++;
    return Math.min(i, a.length - 1);
  }
  const i = lowerBound(a, v) - 1;
  return Math.max(i, 0);
}

/** The shortest signed turn from angle a to b, rad. */
export function angleDiff(a: number, b: number): number {
  let d = (b - a) % (2 * Math.PI);
  if (d > Math.PI) d -= 2 * Math.PI;
  if (d < -Math.PI) d += 2 * Math.PI;
  return d;
}

export interface Pose {
  x: number;
  y: number;
  theta: number;
}

/** Each module's pose at time tNs: linear between the real samples either side (the shorter
 * way round for the heading), held before the first and after the last. Empty when no rows. */
export function posesAt(t: Track, tNs: number): Pose[] {
  const n = rowCount(t);
  if (n === 0) return [];
  const i = indexAtOrBefore(t.t_ns, tNs);
  const a = Math.max(0, Math.min(n - 1, i));
  const b = i < 0 ? 0 : Math.min(n - 1, i + 1);
  const ta = t.t_ns[a];
  const tb = t.t_ns[b];
  const f = b === a || tb <= ta ? 0 : Math.max(0, Math.min(1, (tNs - ta) / (tb - ta)));
  const out: Pose[] = [];
  for (let m = 0; m < t.x.length; m++) {
    const xa = t.x[m][a];
    const ya = t.y[m][a];
    const ha = t.theta[m][a];
    out.push({
      x: xa + (t.x[m][b] - xa) * f,
      y: ya + (t.y[m][b] - ya) * f,
      theta: ha + angleDiff(ha, t.theta[m][b]) * f,
    });
  }
  return out;
}

/** Rows [from, to) of a track (every column), as a new track with the same header. */
export function sliceRows(t: Track, from: number, to: number): Track {
  const out = { ...t } as Record<string, unknown>;
  const src = t as unknown as Record<string, unknown>;
  for (const k of ROW_COLUMNS) if (Array.isArray(src[k])) out[k] = (src[k] as unknown[]).slice(from, to);
  for (const k of NESTED_COLUMNS) if (Array.isArray(src[k])) out[k] = (src[k] as unknown[][]).map((c) => c.slice(from, to));
  return out as unknown as Track;
}

function concatRows(parts: Track[], header: Track): Track {
  const out = { ...header } as Record<string, unknown>;
  const srcs = parts as unknown as Record<string, unknown>[];
  for (const k of ROW_COLUMNS) {
    if (!Array.isArray((header as unknown as Record<string, unknown>)[k])) continue;
    out[k] = srcs.flatMap((p) => (Array.isArray(p[k]) ? (p[k] as unknown[]) : []));
  }
  for (const k of NESTED_COLUMNS) {
    const h = (header as unknown as Record<string, unknown>)[k];
    if (!Array.isArray(h)) continue;
    out[k] = (h as unknown[][]).map((_, c) => srcs.flatMap((p) => ((p[k] as unknown[][] | undefined)?.[c] ?? []) as unknown[]));
  }
  return out as unknown as Track;
}

/** The overview with detail windows spliced in, each over what came before it (a later one
 * wins where two overlap): the rows before detail.from_ns, every detail row, the rows after
 * detail.to_ns. The result covers the overview's span and is `decimated` if any part is.
 * Without a detail, the overview itself. */
export function mergeTrack(overview: Track, ...details: (Track | undefined)[]): Track {
  return details.reduce<Track>((base, detail) => spliceDetail(base, detail), overview);
}

function spliceDetail(base: Track, detail: Track | undefined): Track {
  if (!detail || rowCount(detail) === 0) return base;
  const before = lowerBound(base.t_ns, detail.from_ns);
  const after = indexAtOrBefore(base.t_ns, detail.to_ns) + 1;
  const merged = concatRows([sliceRows(base, 0, before), detail, sliceRows(base, Math.max(after, before), rowCount(base))], base);
  merged.decimated = base.decimated || detail.decimated;
  merged.from_ns = base.from_ns;
  merged.to_ns = base.to_ns;
  return merged;
}

/** Whether a detail holds every state of [fromNs, toNs]. */
function covers(detail: Track | undefined, fromNs: number, toNs: number): boolean {
  return !!detail && !detail.decimated && detail.from_ns <= fromNs && detail.to_ns >= toNs;
}

/** Whether time tNs of the merged view falls at full resolution: the overview is not
 * decimated, or tNs is inside a detail window that is not. */
export function fullResolutionAt(overview: Track, details: readonly (Track | undefined)[], tNs: number): boolean {
  if (!overview.decimated) return true;
  return details.some((d) => covers(d, tNs, tNs));
}

export interface Run<T> {
  /** First row of the run. */
  from: number;
  /** Last row of the run (inclusive). */
  to: number;
  value: T;
}

/** Runs of equal consecutive values of a column; null/undefined values make no run. */
export function runs<T>(col: ArrayLike<T | null | undefined>): Run<T>[] {
  const out: Run<T>[] = [];
  let cur: Run<T> | undefined;
  for (let i = 0; i < col.length; i++) {
    const v = col[i];
    if (v === null || v === undefined) {
      cur = undefined;
      continue;
    }
    if (cur && cur.value === v) cur.to = i;
    else {
      cur = { from: i, to: i, value: v };
      out.push(cur);
    }
  }
  return out;
}

// --- the server's decimation, as the page needs it ------------------------------------------

/** The server's default and ceiling for max_points. */
export const DEFAULT_MAX_POINTS = 2000;
export const MAX_POINTS_CEILING = 20_000;

/** The time buckets of a decimated answer: max_points/2 of them over [from, to]. */
export function buckets(fromNs: number, toNs: number, maxPoints: number): { count: number; widthNs: number } {
  const count = Math.max(1, Math.floor(Math.min(MAX_POINTS_CEILING, Math.max(2, maxPoints)) / 2));
  return { count, widthNs: Math.max(0, toNs - fromNs) / count };
}

/** Which bucket time t falls in (the last bucket takes the window's end). */
export function bucketOf(tNs: number, fromNs: number, toNs: number, maxPoints: number): number {
  const { count, widthNs } = buckets(fromNs, toNs, maxPoints);
  if (widthNs <= 0) return 0;
  return Math.max(0, Math.min(count - 1, Math.floor((tNs - fromNs) / widthNs)));
}

/** How many rows to ask for a window: everything (the ceiling) when its states fit in it, so
 * the answer is at full resolution; else about four rows per plot pixel, never fewer than the
 * overview's. `rateHz` is the session's state rate (0 when unknown). */
export function detailMaxPoints(fromNs: number, toNs: number, rateHz: number, plotPx: number): { maxPoints: number; full: boolean } {
  const states = rateHz > 0 ? ((toNs - fromNs) / 1e9) * rateHz : Infinity;
  if (states * 1.05 + 2 <= MAX_POINTS_CEILING) return { maxPoints: MAX_POINTS_CEILING, full: true };
  const want = Math.round(Math.max(DEFAULT_MAX_POINTS, 4 * plotPx) / 2) * 2;
  return { maxPoints: Math.min(MAX_POINTS_CEILING, want), full: false };
}

/** Whether a window needs a fetch: not when the overview is already at full resolution, nor
 * when a loaded full-resolution detail covers the window. */
export function needsDetail(overview: Track, details: readonly (Track | undefined)[], fromNs: number, toNs: number): boolean {
  if (!overview.decimated) return false;
  return !details.some((d) => covers(d, fromNs, toNs));
}

// --- playback: full resolution ahead of the playhead -----------------------------------------

/** Wall-clock seconds of play one playback window holds (fewer when its states would not fit
 * one full-resolution answer). */
export const PLAYBACK_WINDOW_WALL_S = 60;
/** A new window is fetched when less than this much wall-clock play is loaded ahead, s. */
export const PLAYBACK_AHEAD_WALL_S = 10;
/** Session time kept before the playhead in a new window, s (a step back stays sharp). */
const PLAYBACK_BEHIND_S = 1;

/** The window to fetch at full resolution while playing at `speed` from time tNs, or
 * undefined when a loaded detail already covers what is played next (or the overview is
 * every state). Sized in wall-clock play, within what one answer holds at full resolution
 * (`rateHz` the state rate, 0 when unknown). */
export function playbackWindow(
  overview: Track,
  details: readonly (Track | undefined)[],
  tNs: number,
  speed: number,
  rateHz: number,
  endNs: number,
): { from_ns: number; to_ns: number } | undefined {
  if (!overview.decimated || !(speed > 0) || tNs >= endNs) return undefined;
  const rate = rateHz > 0 ? rateHz : 50;
  // States that fit one answer at full resolution, with the margin detailMaxPoints keeps.
  const fitS = (((MAX_POINTS_CEILING - 2) / 1.05) * 0.95) / rate;
  const windowS = Math.min(fitS, PLAYBACK_WINDOW_WALL_S * speed);
  const aheadS = Math.min(windowS / 2, PLAYBACK_AHEAD_WALL_S * speed);
  const needTo = Math.min(endNs, tNs + aheadS * 1e9);
  if (details.some((d) => covers(d, tNs, needTo))) return undefined;
  const from = Math.max(overview.start_ns, Math.floor(tNs - PLAYBACK_BEHIND_S * 1e9));
  const to = Math.min(endNs, Math.ceil(from + windowS * 1e9));
  return to > from ? { from_ns: from, to_ns: to } : undefined;
}

// --- a session still recording: what was written since the overview was read ----------------

/** The tail starts this long after the overview's last row: times are ns since the epoch, past
 * what a double holds to the nanosecond, and states come at most every 0.5 ms. */
const TAIL_GAP_NS = 1000;

/** The query that reads what a recording session wrote after the overview: from just after its
 * last row to the end (`spanNs` about how long that is), every state while the overview holds
 * every state, else in buckets as wide as the overview's. Undefined when the overview has no
 * rows or outgrew twice its budget: then it is read whole again, in buckets fit to its length. */
export function tailQuery(overview: Track, spanNs: number): { from_ns: number; max_points: number } | undefined {
  const n = rowCount(overview);
  if (n < 2 || n > 2 * DEFAULT_MAX_POINTS) return undefined;
  const first = overview.t_ns[0];
  const last = overview.t_ns[n - 1];
  const from_ns = last + TAIL_GAP_NS;
  if (!overview.decimated) return { from_ns, max_points: MAX_POINTS_CEILING };
  // Two rows a bucket.
  const bucketNs = (last - first) / (n / 2);
  const wanted = 2 * Math.max(1, Math.ceil(Math.max(0, spanNs) / bucketNs));
  return { from_ns, max_points: Math.min(MAX_POINTS_CEILING, wanted) };
}

/** The overview with the rows of a later window (a tail) after its last row appended: the
 * session's extent and the window's end are the tail's. */
export function appendTrack(overview: Track, tail: Track): Track {
  const n = rowCount(overview);
  const last = n ? overview.t_ns[n - 1] : -Infinity;
  const fresh = sliceRows(tail, indexAtOrBefore(tail.t_ns, last) + 1, rowCount(tail));
  const out = concatRows([overview, fresh], overview);
  out.decimated = overview.decimated || (rowCount(fresh) > 0 && tail.decimated);
  out.end_ns = tail.end_ns ?? overview.end_ns;
  out.to_ns = Math.max(overview.to_ns, tail.to_ns);
  return out;
}
