// The session list's pure logic: filtering by robot, local date and mission, the dates and
// robots to offer, a session's mission and its place in a chain of files (previous and next
// part), and the figures shown (durations, sizes, lengths). No DOM.
import type { SessionInfo } from '../types';

export interface SessionFilter {
  /** '' for every robot. */
  robot: string;
  /** A local date 'YYYY-MM-DD', '' for every date. */
  date: string;
  /** Text the mission's name contains (case-insensitive); '' or absent for every session. */
  mission?: string;
}

/** The local calendar date of a time in ns since the epoch, 'YYYY-MM-DD'. */
export function localDate(ns: number): string {
  const d = new Date(ns / 1e6);
  const p = (n: number) => String(n).padStart(2, '0');
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())}`;
}

/** Whether a session's mission contains `text` (case-insensitive, spaces around it ignored);
 * an empty text matches every session, any other text none outside a mission. */
export function missionMatches(s: Pick<SessionInfo, 'mission'>, text: string | undefined): boolean {
  const want = (text ?? '').trim().toLocaleLowerCase();
  if (!want) return true;
  return !!s.mission && s.mission.toLocaleLowerCase().includes(want);
}

/** The sessions that pass the filter: the robot's, started on the date, of a mission whose
 * name contains the text, newest first. */
export function filterSessions(list: SessionInfo[], f: SessionFilter, dateOf: (ns: number) => string = localDate): SessionInfo[] {
  return list
    .filter((s) => (!f.robot || s.robot === f.robot) && (!f.date || dateOf(s.start_ns) === f.date) && missionMatches(s, f.mission))
    .sort((a, b) => b.start_ns - a.start_ns || (a.id < b.id ? -1 : 1));
}

/** The Mission column: the name, with "part N" past the first; '—' outside a mission (a plain
 * session split in parts says only its part). */
export function missionLabel(s: Pick<SessionInfo, 'mission' | 'part'>): string {
  const part = s.part ?? 1;
  if (s.mission) return part > 1 ? `${s.mission} · part ${part}` : s.mission;
  return part > 1 ? `— · part ${part}` : '—';
}

/** A session's neighbours in its chain of files: the one it continues (`previous`, its id
 * even when that file is no longer listed) and the one that continues it (the session whose
 * `previous` is this one). */
export interface ChainLinks {
  previous: { id: string; session: SessionInfo | undefined } | undefined;
  next: SessionInfo | undefined;
}

export function chainLinks(list: readonly SessionInfo[], id: string): ChainLinks {
  const self = list.find((s) => s.id === id);
  const prevId = self?.previous ?? undefined;
  const previous = prevId ? { id: prevId, session: list.find((s) => s.id === prevId) } : undefined;
  // Should two files name the same previous (they do not), the earliest continues it.
  let next: SessionInfo | undefined;
  for (const s of list) if (s.previous === id && s.id !== id && (!next || s.start_ns < next.start_ns)) next = s;
  return { previous, next };
}

/** The robot of a session id (`sim-1-20251214T081320Z`, `sim-1-20251214T081320Z-hull-port`),
 * until the session's own figures say. */
export function robotOfId(id: string): string {
  return id.replace(/-\d{8}T\d{6}Z(-.*)?$/, '');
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
  // Rounded to the tenth shown first, so that 59.97 s reads 1:00.0, not 0:60.0.
  const a = Math.round(Math.abs(s) * 10) / 10;
  const h = Math.floor(a / 3600);
  const m = Math.floor((a % 3600) / 60);
  const sec = a % 60;
  const ss = sec.toFixed(1).padStart(4, '0');
  const body = h > 0 ? `${h}:${String(m).padStart(2, '0')}:${ss}` : `${m}:${ss}`;
  return neg ? `-${body}` : body;
}
