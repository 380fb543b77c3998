// The session list's pure logic: filtering by robot and local date, the dates and robots to
// offer, and the figures shown (durations, sizes, lengths). No DOM.
import type { SessionInfo } from '../types';

export interface SessionFilter {
  /** '' for every robot. */
  robot: string;
  /** A local date 'YYYY-MM-DD', '' for every date. */
  date: string;
}

/** The local calendar date of a time in ns since the epoch, 'YYYY-MM-DD'. */
export function localDate(ns: number): string {
  const d = new Date(ns / 1e6);
  const p = (n: number) => String(n).padStart(2, '0');
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())}`;
}

/** The sessions that pass the filter: the robot's, started on the date, newest first. */
export function filterSessions(list: SessionInfo[], f: SessionFilter, dateOf: (ns: number) => string = localDate): SessionInfo[] {
  return list
    .filter((s) => (!f.robot || s.robot === f.robot) && (!f.date || dateOf(s.start_ns) === f.date))
    .sort((a, b) => b.start_ns - a.start_ns || (a.id < b.id ? -1 : 1));
}

/** Distinct robots, sorted. */
export function robotsOf(list: SessionInfo[]): string[] {
  return [...new Set(list.map((s) => s.robot))].sort();
}

/** Distinct local start dates, newest first. */
export function datesOf(list: SessionInfo[], dateOf: (ns: number) => string = localDate): string[] {
  return [...new Set(list.map((s) => dateOf(s.start_ns)))].sort().reverse();
}

/** A duration in words: "42 s", "3 min 05 s", "1 h 02 min". */
export function formatDuration(s: number | null | undefined): string {
  if (s === null || s === undefined || !Number.isFinite(s) || s < 0) return '—';
  if (s < 60) return `${s < 10 ? s.toFixed(1) : Math.round(s)} s`;
  const total = Math.round(s);
  const h = Math.floor(total / 3600);
  const m = Math.floor((total % 3600) / 60);
  const sec = total % 60;
  if (h > 0) return `${h} h ${String(m).padStart(2, '0')} min`;
  return `${m} min ${String(sec).padStart(2, '0')} s`;
}

/** Bytes in words: "830 B", "12.4 kB", "1.20 MB", "3.1 GB". */
export function formatBytes(b: number | null | undefined): string {
  if (b === null || b === undefined || !Number.isFinite(b) || b < 0) return '—';
  if (b < 1000) return `${b} B`;
  const units = ['kB', 'MB', 'GB', 'TB'];
  let v = b;
  let u = -1;
  while (v >= 1000 && u < units.length - 1) {
    v /= 1000;
    u++;
  }
  return `${v < 10 ? v.toFixed(2) : v < 100 ? v.toFixed(1) : Math.round(v)} ${units[u]}`;
}

/** A length in metres with a sensible precision, '—' when unknown. */
export function formatMetres(m: number | null | undefined, digits = 2): string {
  if (m === null || m === undefined || !Number.isFinite(m)) return '—';
  if (Math.abs(m) < 0.1) return `${(m * 1000).toFixed(m === 0 ? 0 : 1)} mm`;
  return `${m.toFixed(digits)} m`;
}

/** A session time as m:ss.s from its start (h:mm:ss.s past an hour). */
export function formatClock(s: number): string {
  if (!Number.isFinite(s)) return '—';
  const neg = s < 0;
  const a = Math.abs(s);
  const h = Math.floor(a / 3600);
  const m = Math.floor((a % 3600) / 60);
  const sec = a % 60;
  const ss = sec.toFixed(1).padStart(4, '0');
  const body = h > 0 ? `${h}:${String(m).padStart(2, '0')}:${ss}` : `${m}:${ss}`;
  return neg ? `-${body}` : body;
}
