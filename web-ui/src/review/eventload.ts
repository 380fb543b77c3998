// Which of a session's events the review page reads, and when: a day-long fault flapping at the
// control rate is millions of events, so the page reads them by kind (`GET
// /api/sessions/{id}/events?kinds=a,b&offset=N`, `offset` counting among those kinds). At open,
// the kinds listed at first (marks, e-stops and every kind that does not flood the session, as
// the summary counts them); a flooding kind only when the operator switches it on; for a
// session still recording, what each kind held added since, after those held. The events read
// are merged by time. A kind too many to read whole (events.ts `readable`) is read, once
// switched on, within the window the plots are zoomed into when it is short enough
// (WINDOW_READ_S; `?kinds=fault&from_ns=&to_ns=`), and held only for that window: another
// window reads it again, zoomed out it is dropped. Pure (no DOM, no I/O): session.ts does the
// reads.
import type { SessionEvent } from '../types';
import { KEY_KINDS, readable, shownAtFirst, WINDOW_READ_S } from './events';

export { WINDOW_READ_S };

/** A window of log time, ns, both ends included (the events API's `from_ns` and `to_ns`). */
export interface NsWindow {
  from_ns: number;
  to_ns: number;
}

/** One read of the events: only those of `kinds` (never empty: an empty list asks for every
 * kind), leaving out the first `offset` of them (of those in `window` when it is given). */
export interface EventRead {
  kinds: string[];
  offset: number;
  window?: NsWindow;
}

/** A zoom's window, s since the session's origin (undefined: not zoomed). */
export interface Zoom {
  min: number;
  max: number;
}

/** Whether a too-many kind may be read within this zoom: zoomed into a window of at most
 * WINDOW_READ_S (not zoomed, or longer, it may not). */
export function windowShortEnough(zoom: Zoom | undefined): zoom is Zoom {
  return !!zoom && Number.isFinite(zoom.min) && Number.isFinite(zoom.max) && zoom.max >= zoom.min && zoom.max - zoom.min <= WINDOW_READ_S;
}

/** The log-time window, ns, of a zoom (s since `originNs`), rounded outward to whole ns;
 * undefined when it is too long to read a too-many kind in (windowShortEnough). */
export function zoomWindow(zoom: Zoom | undefined, originNs: number): NsWindow | undefined {
  if (!windowShortEnough(zoom)) return undefined;
  return { from_ns: Math.floor(originNs + zoom.min * 1e9), to_ns: Math.ceil(originNs + zoom.max * 1e9) };
}

/** The read of a too-many kind within the zoomed window (every event of it there), or
 * undefined when the window is too long or there is none. */
export function windowRead(kind: string, zoom: Zoom | undefined, originNs: number): EventRead | undefined {
  const window = zoomWindow(zoom, originNs);
  return window && { kinds: [kind], offset: 0, window };
}

/** Whether two windows are the same (undefined is no window). */
export function sameWindow(a: NsWindow | undefined, b: NsWindow | undefined): boolean {
  return !!a && !!b && a.from_ns === b.from_ns && a.to_ns === b.to_ns;
}

/** The kinds read at open, from the summary's counts: the key kinds and every kind not
 * flooding the session (those listed at first), in the summary's order; kinds it counts
 * none of are not asked for. */
export function openKinds(counts: Readonly<Record<string, number>>): string[] {
  return Object.entries(counts)
    .filter(([kind, n]) => n > 0 && shownAtFirst(kind, n) && readable(n))
    .map(([kind]) => kind);
}

/** The kinds read whole that the figures now count too many of (a recording's fault that
 * began flapping after it was read): they are read no more, and their events held go (the
 * kind can then be read within a window, as one too many from the start). */
export function outgrown(counts: Readonly<Record<string, number>> | undefined, loaded: ReadonlySet<string>): string[] {
  return counts ? [...loaded].filter((kind) => !readable(counts[kind] ?? 0)) : [];
}

/** The reads at open: one for every kind listed at first, or none when there is none (a read
 * naming no kind would answer every event). */
export function openReads(counts: Readonly<Record<string, number>>): EventRead[] {
  const kinds = openKinds(counts);
  return kinds.length ? [{ kinds, offset: 0 }] : [];
}

/** A refresh's reads, one per kind, after those held: each kind the figures count more of
 * than the page holds, if the page read it (it stays read when it grows into a flood) or it
 * is listed at first (a kind new to a session still recording, or one whose read failed).
 * Without figures (`counts` undefined), each kind read, after those held. The key kinds
 * first, so that a mark or an e-stop shows before a flood is read. A kind held only within a
 * window (`windowed`) is never among them: the events held are not the first of the session. */
export function refreshReads(
  counts: Readonly<Record<string, number>> | undefined,
  held: ReadonlyMap<string, number>,
  loaded: ReadonlySet<string>,
  windowed: ReadonlySet<string> = new Set(),
): EventRead[] {
  const heldOf = (kind: string) => held.get(kind) ?? 0;
  const kinds = (
    counts
      ? Object.entries(counts)
          .filter(([kind, n]) => n > heldOf(kind) && readable(n) && (loaded.has(kind) || shownAtFirst(kind, n)))
          .map(([kind]) => kind)
      : [...loaded]
  ).filter((kind) => !windowed.has(kind));
  const key = (k: string) => (KEY_KINDS.includes(k) ? 0 : 1);
  return kinds.sort((a, b) => key(a) - key(b)).map((kind) => ({ kinds: [kind], offset: heldOf(kind) }));
}

/** The read of one kind the operator switched on: all of it, after any held. */
export function kindRead(kind: string, held: ReadonlyMap<string, number>): EventRead {
  return { kinds: [kind], offset: held.get(kind) ?? 0 };
}

/** The events held but those of `kind` (`events` itself when it holds none). */
export function withoutKind(events: readonly SessionEvent[], kind: string): readonly SessionEvent[] {
  return events.some((e) => e.kind === kind) ? events.filter((e) => e.kind !== kind) : events;
}

/** `added` merged into `held` (sorted by time) by time: stable, so events at the same time
 * keep the server's order within a read, and those held come before those read after them.
 * `held` itself when nothing is added (the plots redraw their markers on a new array). */
export function mergeEvents(held: readonly SessionEvent[], added: readonly SessionEvent[]): readonly SessionEvent[] {
  if (!added.length) return held;
  // The server sends them in order; a stable sort keeps an answer that is not as it is.
  const more = isSorted(added) ? added : [...added].sort((a, b) => a.t_ns - b.t_ns);
  if (!held.length) return more === added ? [...added] : more;
  const out: SessionEvent[] = new Array(held.length + more.length);
  let i = 0;
  let j = 0;
  let k = 0;
  while (i < held.length && j < more.length) out[k++] = held[i].t_ns <= more[j].t_ns ? held[i++] : more[j++];
  while (i < held.length) out[k++] = held[i++];
  while (j < more.length) out[k++] = more[j++];
  return out;
}

function isSorted(events: readonly SessionEvent[]): boolean {
  for (let i = 1; i < events.length; i++) if (events[i].t_ns < events[i - 1].t_ns) return false;
  return true;
}

/** How many events of each kind the session has, as best known: the summary's count, or those
 * held when more (the events are read after the summary); kinds counted none of are left out.
 * Kinds in `order` first, in that order (a kind's toggle stays where it was), then those held
 * in the order they first occur, then those only the summary counts, in its order. */
export function kindTotals(
  counts: Readonly<Record<string, number>> | undefined,
  held: ReadonlyMap<string, number>,
  order: readonly string[] = [],
): Map<string, number> {
  const total = (kind: string) => Math.max(counts?.[kind] ?? 0, held.get(kind) ?? 0);
  const out = new Map<string, number>();
  for (const kind of [...order, ...held.keys(), ...Object.keys(counts ?? {})]) {
    if (out.has(kind)) continue;
    const n = total(kind);
    if (n > 0) out.set(kind, n);
  }
  return out;
}
