import { describe, expect, it } from 'vitest';
import {
  angleDiff,
  appendTrack,
  bucketOf,
  buckets,
  detailMaxPoints,
  fullResolutionAt,
  indexAtOrBefore,
  lowerBound,
  mergeTrack,
  nearestIndex,
  needsDetail,
  playbackWindow,
  posesAt,
  rowCount,
  runs,
  stepIndex,
  tailQuery,
  wheelRight,
} from '../src/review/columns';
import { PlaybackClock } from '../src/review/clock';
import { parseRoute, routePath } from '../src/review/route';
import {
  chainLinks,
  datesOf,
  filterSessions,
  formatBytes,
  formatClock,
  formatDuration,
  formatMetres,
  missionLabel,
  missionMatches,
  robotOfId,
  robotsOf,
} from '../src/review/sessions';
import { query } from '../src/api';
import type { SessionInfo, Track } from '../src/types';

/** A track of n rows at 20 ms from t0, one module moving along x at 1 m/s, one joint. */
function track(n: number, t0 = 1_000_000_000, decimated = false, tag = 0): Track {
  const t = Array.from({ length: n }, (_, i) => t0 + i * 20_000_000);
  const xs = t.map((tt) => (tt - 1_000_000_000) / 1e9);
  const nul = t.map(() => null);
  return {
    robot: 'r',
    modules: 1,
    joints: 1,
    start_ns: 1_000_000_000,
    end_ns: t0 + n * 20_000_000,
    from_ns: t[0] ?? t0,
    to_ns: t[n - 1] ?? t0,
    decimated,
    t_ns: t,
    mode: t.map(() => 'teleop'),
    x: [xs],
    y: [t.map(() => tag)],
    theta: [t.map(() => 0)],
    joint_angle: [t.map(() => 0.1)],
    joint_desired: [t.map(() => 0.2)],
    joint_error: [t.map(() => 0.1)],
    cmd_v: t.map(() => 1),
    cmd_omega: t.map(() => 0),
    asked_v: t.map(() => 1),
    asked_omega: t.map(() => 0),
    source: t.map(() => 'teleop'),
    wheel_right: [nul],
    wheel_left: [nul],
    wheel_cmd_right: [nul],
    wheel_cmd_left: [nul],
  };
}

describe('column lookups', () => {
  const a = [10, 20, 20, 30];
  it('lowerBound and indexAtOrBefore', () => {
    expect(lowerBound(a, 5)).toBe(0);
    expect(lowerBound(a, 20)).toBe(1);
    expect(lowerBound(a, 31)).toBe(4);
    expect(indexAtOrBefore(a, 5)).toBe(-1);
    expect(indexAtOrBefore(a, 20)).toBe(2);
    expect(indexAtOrBefore(a, 29)).toBe(2);
    expect(indexAtOrBefore(a, 99)).toBe(3);
  });
  it('nearestIndex', () => {
    expect(nearestIndex([], 3)).toBe(-1);
    expect(nearestIndex(a, 0)).toBe(0);
    expect(nearestIndex(a, 14)).toBe(0);
    expect(nearestIndex(a, 16)).toBe(1);
    expect(nearestIndex(a, 100)).toBe(3);
  });
  it('stepIndex moves to a different time, clamped at the ends', () => {
    expect(stepIndex(a, 10, 1)).toBe(1);
    expect(stepIndex(a, 20, 1)).toBe(3);
    expect(stepIndex(a, 15, 1)).toBe(1);
    expect(stepIndex(a, 30, 1)).toBe(3);
    expect(stepIndex(a, 30, -1)).toBe(2);
    expect(stepIndex(a, 20, -1)).toBe(0);
    expect(stepIndex(a, 10, -1)).toBe(0);
    expect(stepIndex([], 1, 1)).toBe(-1);
  });
});

describe('poses', () => {
  it('angleDiff takes the short way round', () => {
    expect(angleDiff(3, -3)).toBeCloseTo(2 * Math.PI - 6, 12);
    expect(angleDiff(-3, 3)).toBeCloseTo(6 - 2 * Math.PI, 12);
    expect(angleDiff(0.1, 0.3)).toBeCloseTo(0.2, 12);
  });
  it('interpolates between samples and holds at the ends', () => {
    const t = track(3); // x = 0, 0.02, 0.04 at t0, +20 ms, +40 ms
    expect(posesAt(t, 1_010_000_000)[0].x).toBeCloseTo(0.01, 9);
    expect(posesAt(t, 0)[0].x).toBe(0);
    expect(posesAt(t, 9e9)[0].x).toBeCloseTo(0.04, 12);
    expect(posesAt(track(0), 5)).toEqual([]);
  });
  it('interpolates the heading across ±pi', () => {
    const t = track(2);
    t.theta = [[3.1, -3.1]];
    const h = posesAt(t, 1_010_000_000)[0].theta;
    expect(Math.abs(Math.abs(h) - Math.PI)).toBeLessThan(1e-9);
  });
});

describe('merging a detail window into the overview', () => {
  it('keeps the overview outside and the detail inside, every column alike', () => {
    const ov = track(100, 1_000_000_000, true, 1); // 0..1.98 s
    const det = track(10, 1_500_000_000, false, 2); // 0.5..0.68 s
    det.from_ns = 1_500_000_000;
    det.to_ns = 1_680_000_000;
    const m = mergeTrack(ov, det);
    const before = ov.t_ns.filter((t) => t < det.from_ns).length;
    const after = ov.t_ns.filter((t) => t > det.to_ns).length;
    expect(rowCount(m)).toBe(before + 10 + after);
    expect(m.x[0].length).toBe(rowCount(m));
    expect(m.source.length).toBe(rowCount(m));
    expect(m.y[0].slice(before, before + 10)).toEqual(Array(10).fill(2));
    expect(m.y[0][before - 1]).toBe(1);
    expect(m.y[0][before + 10]).toBe(1);
    // Still in time order.
    for (let i = 1; i < m.t_ns.length; i++) expect(m.t_ns[i]).toBeGreaterThanOrEqual(m.t_ns[i - 1]);
    expect(m.decimated).toBe(true);
    expect(m.from_ns).toBe(ov.from_ns);
    // The parts are not changed.
    expect(rowCount(ov)).toBe(100);
  });
  it('reads the right wheel under either name', () => {
    expect(wheelRight({ wheel_right: [[1]] })).toEqual([[1]]);
    expect(wheelRight({ wheel: [[2]] })).toEqual([[2]]);
    expect(wheelRight({})).toEqual([]);
  });
  it('without a detail, the overview itself', () => {
    const ov = track(5);
    expect(mergeTrack(ov, undefined)).toBe(ov);
  });
  it('says where the view is at full resolution and when a fetch is needed', () => {
    const ov = track(100, 1_000_000_000, true);
    const det = track(10, 1_500_000_000, false);
    expect(fullResolutionAt(ov, [det], 1_600_000_000)).toBe(true);
    expect(fullResolutionAt(ov, [det], 1_900_000_000)).toBe(false);
    expect(fullResolutionAt(track(3), [], 0)).toBe(true);
    expect(needsDetail(track(3), [], 0, 1e9)).toBe(false);
    expect(needsDetail(ov, [det], 1_550_000_000, 1_600_000_000)).toBe(false);
    expect(needsDetail(ov, [det], 1_400_000_000, 1_600_000_000)).toBe(true);
    expect(needsDetail(ov, [], 0, 1)).toBe(true);
  });
  it("splices two windows, the zoom's and the cursor's, and neither replaces the other", () => {
    const ov = track(100, 1_000_000_000, true, 1); // 0..1.98 s
    const zoom = track(10, 1_200_000_000, false, 2); // 0.2..0.38 s
    const cursor = track(10, 1_600_000_000, false, 3); // 0.6..0.78 s
    const m = mergeTrack(ov, zoom, cursor);
    const tag = (tNs: number) => m.y[0][m.t_ns.indexOf(tNs)];
    expect(m.y[0].filter((y) => y === 2)).toHaveLength(10);
    expect(m.y[0].filter((y) => y === 3)).toHaveLength(10);
    expect(tag(1_300_000_000)).toBe(2);
    expect(tag(1_700_000_000)).toBe(3);
    expect(tag(1_900_000_000)).toBe(1);
    for (let i = 1; i < m.t_ns.length; i++) expect(m.t_ns[i]).toBeGreaterThan(m.t_ns[i - 1]);
    // Where they overlap, the later one's rows.
    const late = track(10, 1_300_000_000, false, 3); // 0.3..0.48 s
    const o = mergeTrack(ov, zoom, late);
    expect(o.y[0][o.t_ns.indexOf(1_340_000_000)]).toBe(3);
    expect(o.y[0][o.t_ns.indexOf(1_260_000_000)]).toBe(2);
    // Either window is full resolution, and either is cover for a fetch or for playback.
    expect(fullResolutionAt(ov, [zoom, cursor], 1_300_000_000)).toBe(true);
    expect(fullResolutionAt(ov, [zoom, cursor], 1_700_000_000)).toBe(true);
    expect(fullResolutionAt(ov, [zoom, cursor], 1_500_000_000)).toBe(false);
    expect(needsDetail(ov, [zoom, cursor], 1_250_000_000, 1_300_000_000)).toBe(false);
    expect(needsDetail(ov, [zoom, cursor], 1_650_000_000, 1_700_000_000)).toBe(false);
    expect(needsDetail(ov, [zoom, cursor], 1_300_000_000, 1_700_000_000)).toBe(true);
  });
});

describe('a session still recording: the tail after the overview', () => {
  it('asks from just after the last row: every state while the overview has every state', () => {
    const ov = track(100); // rows every 20 ms from 1 s
    expect(tailQuery(ov, 5e9)).toEqual({ from_ns: ov.t_ns[99] + 1000, max_points: 20_000 });
  });
  it("in buckets as wide as the overview's once it is decimated", () => {
    // 2000 rows over 1000 s: 1000 buckets of 1 s.
    const ov = { ...track(2000), decimated: true };
    ov.t_ns = ov.t_ns.map((_, i) => 1e9 + i * 0.5e9);
    expect(tailQuery(ov, 5e9)!.max_points).toBe(2 * Math.ceil(5e9 / (1999 * 0.5e9 / 1000)));
    expect(tailQuery(ov, 0)!.max_points).toBe(2);
    expect(tailQuery(ov, 1e15)!.max_points).toBe(20_000);
  });
  it('asks for the whole session again once the overview outgrew twice its budget, or has no rows', () => {
    expect(tailQuery(track(4001), 5e9)).toBeUndefined();
    expect(tailQuery(track(4000), 5e9)).toBeDefined();
    expect(tailQuery(track(0), 5e9)).toBeUndefined();
  });
  it("appends the rows after the last one, every column, with the tail's end", () => {
    const ov = track(100, 1_000_000_000, false, 1); // to 2.98 s
    const tail = track(20, ov.t_ns[98], false, 2); // from the last row but one: two seen already
    tail.end_ns = 9e9;
    tail.to_ns = 8e9;
    const m = appendTrack(ov, tail);
    expect(rowCount(m)).toBe(118);
    expect(m.x[0]).toHaveLength(118);
    expect(m.source).toHaveLength(118);
    expect(m.y[0].slice(99)).toEqual([1, ...Array(18).fill(2)]);
    for (let i = 1; i < m.t_ns.length; i++) expect(m.t_ns[i]).toBeGreaterThan(m.t_ns[i - 1]);
    expect(m.end_ns).toBe(9e9);
    expect(m.to_ns).toBe(8e9);
    expect(m.decimated).toBe(false);
    expect(appendTrack(ov, { ...tail, decimated: true }).decimated).toBe(true);
    // Nothing new: the same rows.
    expect(rowCount(appendTrack(ov, track(0)))).toBe(100);
  });
});

describe('runs (source bands)', () => {
  it('groups equal neighbours and breaks at nulls', () => {
    expect(runs(['a', 'a', null, 'a', 'b', 'b'])).toEqual([
      { from: 0, to: 1, value: 'a' },
      { from: 3, to: 3, value: 'a' },
      { from: 4, to: 5, value: 'b' },
    ]);
    expect(runs([])).toEqual([]);
  });
});

describe('bucket math', () => {
  it('max_points/2 buckets over the window, the end in the last one', () => {
    expect(buckets(0, 1000, 2000)).toEqual({ count: 1000, widthNs: 1 });
    expect(buckets(0, 1000, 50_000).count).toBe(10_000);
    expect(bucketOf(0, 0, 1000, 2000)).toBe(0);
    expect(bucketOf(999.5, 0, 1000, 2000)).toBe(999);
    expect(bucketOf(1000, 0, 1000, 2000)).toBe(999);
    expect(bucketOf(-5, 0, 1000, 2000)).toBe(0);
  });
  it('asks for full resolution when the window fits, else about 4 rows per pixel', () => {
    // 60 s at 50 Hz = 3000 states: full.
    expect(detailMaxPoints(0, 60e9, 50, 800)).toEqual({ maxPoints: 20_000, full: true });
    // 30 min at 50 Hz = 90,000 states: decimated, 3200 rows for 800 px.
    expect(detailMaxPoints(0, 1800e9, 50, 800)).toEqual({ maxPoints: 3200, full: false });
    expect(detailMaxPoints(0, 1800e9, 50, 100).maxPoints).toBe(2000);
    expect(detailMaxPoints(0, 1800e9, 50, 10_000).maxPoints).toBe(20_000);
    expect(detailMaxPoints(0, 1e9, 0, 800).full).toBe(false);
  });
});

describe('full resolution ahead of the playhead', () => {
  // An overview of 10 min at 50 Hz, decimated; times in ns from 1 s.
  const ov = { ...track(100), decimated: true, start_ns: 1e9 };
  const end = 1e9 + 600e9;
  const win = (fromS: number, toS: number, decimated = false) => ({ ...track(2), decimated, from_ns: 1e9 + fromS * 1e9, to_ns: 1e9 + toS * 1e9 });
  it('asks a minute of wall-clock play from just behind the playhead', () => {
    const w = playbackWindow(ov, [], 1e9 + 100e9, 1, 50, end)!;
    expect(w.from_ns).toBe(1e9 + 99e9);
    expect(w.to_ns).toBe(1e9 + 159e9);
  });
  it('at speed, as much as one full-resolution answer holds, never past the end', () => {
    const w = playbackWindow(ov, [], 1e9 + 100e9, 16, 50, end)!;
    const states = ((w.to_ns - w.from_ns) / 1e9) * 50;
    expect(states).toBeGreaterThan(15_000);
    expect(detailMaxPoints(w.from_ns, w.to_ns, 50, 800).full).toBe(true);
    const last = playbackWindow(ov, [], 1e9 + 590e9, 16, 50, end)!;
    expect(last.to_ns).toBe(end);
  });
  it('asks nothing while the detail covers what is played next, nor for a full overview', () => {
    expect(playbackWindow(ov, [win(99, 159)], 1e9 + 120e9, 1, 50, end)).toBeUndefined();
    // Less than 10 s of play left in it: the next window.
    expect(playbackWindow(ov, [win(99, 159)], 1e9 + 150e9, 1, 50, end)?.from_ns).toBe(1e9 + 149e9);
    // A decimated detail is no cover; nor is one behind the playhead.
    expect(playbackWindow(ov, [win(99, 159, true)], 1e9 + 120e9, 1, 50, end)).toBeDefined();
    expect(playbackWindow(ov, [win(0, 60)], 1e9 + 120e9, 1, 50, end)).toBeDefined();
    // The end of the session covered: nothing more to ask.
    expect(playbackWindow(ov, [win(590, 600)], 1e9 + 595e9, 4, 50, end)).toBeUndefined();
    expect(playbackWindow(ov, [], end, 1, 50, end)).toBeUndefined();
    expect(playbackWindow({ ...ov, decimated: false }, [], 1e9 + 100e9, 1, 50, end)).toBeUndefined();
  });
});

describe('playback clock', () => {
  it('advances at speed while playing and stops at the end', () => {
    const c = new PlaybackClock(10);
    expect(c.at(0)).toBe(0);
    c.play(1000);
    expect(c.at(2000)).toBeCloseTo(1, 12);
    c.setSpeed(4, 2000);
    expect(c.at(2500)).toBeCloseTo(3, 12);
    c.pause(2500);
    expect(c.at(9000)).toBeCloseTo(3, 12);
    c.play(9000);
    expect(c.at(30_000)).toBe(10);
    expect(c.playing).toBe(false);
    // Playing at the end starts over.
    c.play(30_000);
    expect(c.at(30_000)).toBe(0);
  });
  it('seek clamps and keeps playing', () => {
    const c = new PlaybackClock(10);
    c.seek(20, 0);
    expect(c.at(0)).toBe(10);
    c.seek(-1, 0);
    expect(c.at(0)).toBe(0);
    c.play(0);
    c.seek(5, 100);
    expect(c.at(1100)).toBeCloseTo(6, 12);
    c.setSpeed(64, 1100);
    expect(c.at(1150)).toBeCloseTo(6 + 3.2, 9);
    expect(c.at(1200)).toBe(10);
    c.setEnd(20, 1200);
    expect(c.end).toBe(20);
    expect(c.at(1200)).toBe(10);
  });
});

describe('routes', () => {
  it('parses and builds', () => {
    expect(parseRoute('/')).toEqual({ page: 'live' });
    expect(parseRoute('/sessions')).toEqual({ page: 'sessions' });
    expect(parseRoute('/sessions/')).toEqual({ page: 'sessions' });
    expect(parseRoute('/sessions/sim-1-20251214T081320Z')).toEqual({ page: 'session', id: 'sim-1-20251214T081320Z' });
    expect(parseRoute('/sessions/a/b')).toEqual({ page: 'live' });
    expect(routePath({ page: 'session', id: 'a b' })).toBe('/sessions/a%20b');
    expect(parseRoute(routePath({ page: 'session', id: 'a b' }))).toEqual({ page: 'session', id: 'a b' });
  });
  it('query strings hold big integers exactly as given', () => {
    expect(query({})).toBe('');
    expect(query({ from_ns: 1797438047459143168, max_points: 2000, x: undefined })).toBe('?from_ns=1797438047459143168&max_points=2000');
  });
});

describe('session list', () => {
  const s = (id: string, robot: string, start: number): SessionInfo => ({ id, robot, start_ns: start, end_ns: null, bytes: 1, messages: 1 });
  const day = (ns: number) => (ns < 100 ? '2026-01-01' : '2026-01-02');
  const list = [s('a', 'sim-1', 10), s('b', 'sim-2', 20), s('c', 'sim-1', 200)];
  it('filters by robot and date, newest first', () => {
    expect(filterSessions(list, { robot: '', date: '' }, day).map((x) => x.id)).toEqual(['c', 'b', 'a']);
    expect(filterSessions(list, { robot: 'sim-1', date: '' }, day).map((x) => x.id)).toEqual(['c', 'a']);
    expect(filterSessions(list, { robot: 'sim-1', date: '2026-01-01' }, day).map((x) => x.id)).toEqual(['a']);
    expect(filterSessions(list, { robot: 'sim-3', date: '' }, day)).toEqual([]);
    expect(robotsOf(list)).toEqual(['sim-1', 'sim-2']);
    expect(datesOf(list, day)).toEqual(['2026-01-02', '2026-01-01']);
  });
  it('filters by mission: text the name contains, any case; with the robot and date filters', () => {
    const m = (id: string, robot: string, start: number, mission: string | null): SessionInfo => ({ ...s(id, robot, start), mission });
    const ml = [m('a', 'sim-1', 10, 'Hull port side'), m('b', 'sim-2', 20, 'Hull starboard'), m('c', 'sim-1', 200, null), m('d', 'sim-1', 300, 'Tank 3')];
    expect(filterSessions(ml, { robot: '', date: '', mission: 'hull' }, day).map((x) => x.id)).toEqual(['b', 'a']);
    expect(filterSessions(ml, { robot: 'sim-1', date: '', mission: 'HULL' }, day).map((x) => x.id)).toEqual(['a']);
    expect(filterSessions(ml, { robot: '', date: '2026-01-02', mission: 'tank' }, day).map((x) => x.id)).toEqual(['d']);
    expect(filterSessions(ml, { robot: '', date: '', mission: '  ' }, day)).toHaveLength(4);
    expect(filterSessions(ml, { robot: '', date: '' }, day)).toHaveLength(4);
    expect(missionMatches({ mission: null }, 'x')).toBe(false);
    expect(missionMatches({}, '')).toBe(true);
  });
  it('the Mission column: the name, and the part past the first', () => {
    expect(missionLabel({ mission: 'Hull port side', part: 1 })).toBe('Hull port side');
    expect(missionLabel({ mission: 'Hull port side', part: 3 })).toBe('Hull port side · part 3');
    expect(missionLabel({ mission: null, part: 1 })).toBe('—');
    expect(missionLabel({ mission: null, part: 2 })).toBe('— · part 2');
    expect(missionLabel({})).toBe('—');
  });
  it('links a part to the previous and the next one', () => {
    const p = (id: string, start: number, previous: string | null): SessionInfo => ({ ...s(id, 'sim-1', start), mission: 'M', previous });
    const chain = [p('one', 10, null), p('two', 20, 'one'), p('three', 30, 'two'), p('other', 40, null), p('orphan', 50, 'deleted')];
    expect(chainLinks(chain, 'one')).toEqual({ previous: undefined, next: chain[1] });
    expect(chainLinks(chain, 'two')).toEqual({ previous: { id: 'one', session: chain[0] }, next: chain[2] });
    expect(chainLinks(chain, 'three')).toEqual({ previous: { id: 'two', session: chain[1] }, next: undefined });
    expect(chainLinks(chain, 'other')).toEqual({ previous: undefined, next: undefined });
    // A previous part no longer listed is still named.
    expect(chainLinks(chain, 'orphan').previous).toEqual({ id: 'deleted', session: undefined });
    expect(chainLinks(chain, 'unknown')).toEqual({ previous: undefined, next: undefined });
  });
  it('reads the robot from a session id, a mission suffix or not', () => {
    expect(robotOfId('sim-1-20251214T081320Z')).toBe('sim-1');
    expect(robotOfId('sim-1-20251214T081320Z-hull-port-side')).toBe('sim-1');
    expect(robotOfId('crawler-a')).toBe('crawler-a');
  });
  it('formats', () => {
    expect(formatDuration(4.25)).toBe('4.3 s');
    expect(formatDuration(42)).toBe('42 s');
    expect(formatDuration(185)).toBe('3 min 05 s');
    expect(formatDuration(3720)).toBe('1 h 02 min');
    expect(formatDuration(null)).toBe('—');
    expect(formatBytes(830)).toBe('830 B');
    expect(formatBytes(12_400)).toBe('12.4 kB');
    expect(formatBytes(1_200_000)).toBe('1.20 MB');
    expect(formatMetres(0.0123)).toBe('12.3 mm');
    expect(formatMetres(3.456)).toBe('3.46 m');
    expect(formatMetres(null)).toBe('—');
    expect(formatClock(65.25)).toBe('1:05.3');
    expect(formatClock(3725)).toBe('1:02:05.0');
    // A tenth that rounds up carries into the minute and the hour.
    expect(formatClock(59.97)).toBe('1:00.0');
    expect(formatClock(3599.96)).toBe('1:00:00.0');
    expect(formatClock(-59.97)).toBe('-1:00.0');
  });
});

import { ReplayModel, stateAt, trackBox } from '../src/review/replay';

describe('replay model', () => {
  it('fills traces up to the cursor, appends going forward, restarts going back', () => {
    const t = track(50); // x = 0 .. 0.98 over 0 .. 0.98 s
    const m = new ReplayModel('r');
    m.show(t, 1_000_000_000 + 200_000_000); // 0.2 s: rows 0..10
    expect(m.traces[0].length).toBe(11);
    expect(m.now).toBeCloseTo(0.2, 9);
    expect(m.state!.modules[0].x).toBeCloseTo(0.2, 9);
    const clears = m.clears;
    m.show(t, 1_000_000_000 + 410_000_000); // 0.41 s: rows 0..20
    expect(m.traces[0].length).toBe(21);
    expect(m.clears).toBe(clears);
    expect(m.state!.modules[0].x).toBeCloseTo(0.41, 9);
    m.show(t, 1_000_000_000 + 100_000_000);
    expect(m.traces[0].length).toBe(6);
    expect(m.clears).toBe(clears + 1);
    // Before the first row: no trace, the chain at the first pose.
    m.show(t, 0);
    expect(m.traces[0].length).toBe(0);
    expect(m.state!.modules[0].x).toBe(0);
  });
  it('a state from a row, a box around the path', () => {
    const t = track(3);
    const s = stateAt(t, 1, t.t_ns[1]);
    expect(s.mode).toBe('teleop');
    expect(s.joints[0]).toEqual({ angle: 0.1, desired: 0.2, error: 0.1 });
    expect(s.cmd).toEqual({ v: 1, omega: 0 });
    expect(trackBox(t)).toEqual({ x0: 0, y0: 0, x1: 0.04, y1: 0 });
    expect(trackBox(track(0))).toBeUndefined();
  });
});

import { stateLabel } from '../src/review/list';

describe('the session list', () => {
  const entry = (over: Partial<SessionInfo>): SessionInfo => ({ id: 'r1-x', robot: 'r1', start_ns: 1, end_ns: 2, bytes: 10, messages: 1, ...over });
  it('says a file the server is rewriting after a crash is recovering, until it is done', () => {
    expect(stateLabel(entry({ recovering: true }), false)).toBe('recovering');
    expect(stateLabel(entry({ recovering: false }), false)).toBe('finished');
    expect(stateLabel(entry({}), false)).toBe('finished');
    expect(stateLabel(entry({ end_ns: null }), true)).toBe('recording');
  });
});
