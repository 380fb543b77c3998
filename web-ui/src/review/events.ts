// A session's events as the review page lists and draws them, for a handful as for 300,000 (a
// fault flapping at the control rate makes a `fault` and a `mode` event every tick). The list
// is windowed: only the rows in view (and a few either side) are in the DOM, over the events of
// the kinds shown; a kind with more events than a list can usefully show is hidden at first
// (and not even read until it is switched on: eventload.ts), except marks and e-stops, which
// are what a review looks for. The plots draw at most one line per kind and pixel column.
// Pure (no DOM).
import { lowerBound } from './columns';
import { formatClock } from './sessions';
import type { SessionEvent } from '../types';

/** The kinds always shown at first, however many: what a review looks for. */
export const KEY_KINDS: readonly string[] = ['mark', 'estop'];
/** A kind with more events than this is hidden from the list at first (a flood). */
export const FLOOD_EVENTS = 1000;
/** A kind with more events than this is never read by the page (a fault flapping at the
 * control rate all day: millions of events, hundreds of MB of JSON, more than a browser tab
 * should parse and hold); the .mcap in Foxglove has them. 150,000 take 1.6-2.7 s to read. */
export const MAX_READ_EVENTS = 500_000;

/** The longest zoomed window, s, within which the page reads a kind too many to read whole
 * (once switched on; eventload.ts): 10 min of a fault flapping at 200 Hz is 120,000 events,
 * which the page reads in about 2 s (a finished session's server reads the window through its
 * index, without the rest of the flood). */
export const WINDOW_READ_S = 600;

/** Whether the page may read a kind of `count` events. */
export function readable(count: number): boolean {
  return count <= MAX_READ_EVENTS;
}

/** Up to this many rows the list holds them all; beyond, the rows in view. */
export const ALL_ROWS = 200;
/** Rows drawn either side of those in view, so that a scroll shows no gap before it is drawn. */
export const OVERSCAN_ROWS = 10;

/** Events per kind, in the order the kinds first occur. */
export function kindCounts(events: readonly SessionEvent[]): Map<string, number> {
  const counts = new Map<string, number>();
  for (const e of events) counts.set(e.kind, (counts.get(e.kind) ?? 0) + 1);
  return counts;
}

/** Whether a kind is listed until the operator says otherwise. */
export function shownAtFirst(kind: string, count: number): boolean {
  return KEY_KINDS.includes(kind) || count <= FLOOD_EVENTS;
}

/** The positions in `events` of those of the kinds shown, in order. */
export function shownIndices(events: readonly SessionEvent[], shown: ReadonlySet<string>): Int32Array {
  const out = new Int32Array(events.length);
  let n = 0;
  for (let i = 0; i < events.length; i++) if (shown.has(events[i].kind)) out[n++] = i;
  return out.slice(0, n);
}

/** The rows [from, to) of a list of `count` rows of `rowPx` each to put in the DOM, scrolled
 * `scrollTop` px into a view `viewPx` high: all of them up to ALL_ROWS, else those in view and
 * OVERSCAN_ROWS either side (a view not laid out yet, 0 px high, counts as ALL_ROWS rows). */
export function rowWindow(count: number, scrollTop: number, viewPx: number, rowPx: number): { from: number; to: number } {
  if (count <= ALL_ROWS) return { from: 0, to: count };
  const inView = viewPx > 0 ? Math.ceil(viewPx / rowPx) + 1 : ALL_ROWS;
  const first = Math.min(Math.max(0, Math.floor(scrollTop / rowPx)), Math.max(0, count - inView));
  return { from: Math.max(0, first - OVERSCAN_ROWS), to: Math.min(count, first + inView + OVERSCAN_ROWS) };
}

/** One kind's event times, s since the session's start, sorted. */
export interface KindTimes {
  kind: string;
  s: Float64Array;
}

/** Each kind's event times, s since `originNs`: the key kinds last (drawn over the others). */
export function timesByKind(events: readonly SessionEvent[], originNs: number): KindTimes[] {
  const groups = new Map<string, number[]>();
  for (const e of events) {
    let g = groups.get(e.kind);
    if (!g) groups.set(e.kind, (g = []));
    g.push((e.t_ns - originNs) / 1e9);
  }
  const key = (k: string) => (KEY_KINDS.includes(k) ? 1 : 0);
  return [...groups]
    .map(([kind, s]) => ({ kind, s: Float64Array.from(s).sort() }))
    .sort((a, b) => key(a.kind) - key(b.kind));
}

/** The times among `times` (sorted) in [min, max] to draw, one per slot `slot` wide from
 * `min` (a pixel column): the first in each slot, so at most (max - min) / slot + 1 of them
 * however many there are, each found by a binary search. */
export function markerTimes(times: ArrayLike<number>, min: number, max: number, slot: number): number[] {
  const out: number[] = [];
  if (!(max >= min) || !(slot > 0)) return out;
  let i = lowerBound(times, min);
  while (i < times.length && times[i] <= max) {
    out.push(times[i]);
    // (At least one on: rounding may put the next slot's start at this very time.)
    i = Math.max(i + 1, lowerBound(times, min + (Math.floor((times[i] - min) / slot) + 1) * slot));
  }
  return out;
}

/** "150,000 fault and 150,001 mode" (the kinds in the order given), '' for none. */
function kindList(counts: [string, number][]): string {
  const items = counts.map(([k, n]) => `${n.toLocaleString('en-US')} ${k}`);
  return items.length <= 1 ? (items[0] ?? '') : `${items.slice(0, -1).join(', ')} and ${items.at(-1)}`;
}

/** A window of the session, s since its origin (the plots' zoom). */
export interface SWindow {
  fromS: number;
  toS: number;
}

/** A kind too many to read whole, held only within a window: that window and how many of the
 * kind's events it holds. */
export interface WindowHeld extends SWindow {
  held: number;
}

/** "10:00.0–10:10.0". */
export function windowLabel(w: SWindow): string {
  return `${formatClock(w.fromS)}–${formatClock(w.toS)}`;
}

/** A windowed kind's count on its toggle: "4,320,000 · 36,000 in view". */
export function windowCount(total: number, held: number): string {
  return `${total.toLocaleString('en-US')} · ${held.toLocaleString('en-US')} in view`;
}

/** What the kinds too many to read whole can be read within (hiddenLine): `window` the
 * zoomed window when it is short enough to read them in (eventload.ts `windowShortEnough`),
 * `windowed` the kinds held only within a window, `loading` the kinds being read. */
export interface WindowKinds {
  window?: SWindow;
  windowed?: ReadonlyMap<string, WindowHeld>;
  loading?: ReadonlySet<string>;
}

/** What is not listed, in the order given: the kinds read but hidden (drawn as ticks on the
 * plots) and those not read (`loaded`: the kinds read, undefined for all; those not read draw
 * nothing, their toggle reads them), of those too many to read whole, what is held of them
 * (`windows`: those of a zoomed window) or how to see them, and where every event is. '' when
 * all are listed. */
export function hiddenLine(
  counts: ReadonlyMap<string, number>,
  shown: ReadonlySet<string>,
  loaded?: ReadonlySet<string>,
  windows: WindowKinds = {},
): string {
  const windowed = windows.windowed ?? new Map<string, WindowHeld>();
  const isLoaded = (k: string) => !loaded || loaded.has(k);
  const all = [...counts].filter(([k]) => !windowed.has(k) || isLoaded(k));
  const hidden = all.filter(([k]) => !shown.has(k));
  const parts: string[] = [];
  const ticked = kindList(hidden.filter(([k]) => isLoaded(k)));
  if (ticked) parts.push(`${ticked} events not listed (ticks along the top of the plots)`);
  const unreadAll = hidden.filter(([k, n]) => !isLoaded(k) && readable(n));
  const unread = kindList(unreadAll.filter(([k]) => !windows.loading?.has(k)));
  if (unread) parts.push(`${unread} events not loaded (switch a kind on to fetch it)`);
  for (const [k, n] of unreadAll.filter(([k]) => windows.loading?.has(k))) parts.push(`${k}: fetching its ${n.toLocaleString('en-US')} events…`);
  const w = windows.window;
  const tooManyOf = hidden.filter(([k, n]) => !isLoaded(k) && !readable(n));
  const fetching = w ? tooManyOf.filter(([k]) => windows.loading?.has(k)) : [];
  for (const [k] of fetching) parts.push(`${k}: fetching the events of ${windowLabel(w!)}…`);
  const tooMany = kindList(tooManyOf.filter((e) => !fetching.includes(e)));
  if (tooMany)
    parts.push(
      w
        ? `${tooMany} events too many to load here (switch one on for those of ${windowLabel(w)}, or open the .mcap in Foxglove)`
        : `${tooMany} events too many to load here (open the .mcap in Foxglove for them)`,
    );
  for (const [k, n] of counts) {
    const h = windowed.get(k);
    if (h && !isLoaded(k))
      parts.push(`${k}: the ${h.held.toLocaleString('en-US')} events of ${windowLabel(h)} ${shown.has(k) ? 'listed' : 'held'} (of ${n.toLocaleString('en-US')})`);
  }
  return parts.length ? `${parts.join('; ')}; every event is in the downloaded .mcap.` : '';
}
