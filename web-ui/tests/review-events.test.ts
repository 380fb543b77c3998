import { describe, expect, it } from 'vitest';
import {
  ALL_ROWS,
  FLOOD_EVENTS,
  hiddenLine,
  MAX_READ_EVENTS,
  readable,
  kindCounts,
  markerTimes,
  OVERSCAN_ROWS,
  rowWindow,
  shownAtFirst,
  shownIndices,
  timesByKind,
  windowCount,
  windowLabel,
} from '../src/review/events';
import type { SessionEvent } from '../src/types';

const ev = (s: number, kind: string): SessionEvent => ({ t_ns: 1e12 + s * 1e9, kind, detail: '' });

/** A fault and a mode event every 20 ms for `seconds`, a mark and an e-stop among them. */
function flood(seconds: number): SessionEvent[] {
  const out: SessionEvent[] = [];
  for (let i = 0; i < seconds * 50; i++) out.push(ev(i / 50, 'fault'), ev(i / 50, 'mode'));
  out.splice(1001, 0, ev(10, 'mark'));
  out.splice(2001, 0, ev(20, 'estop'));
  return out;
}

describe('the events listed', () => {
  it('counts each kind, in the order the kinds first occur', () => {
    expect([...kindCounts(flood(30))]).toEqual([
      ['fault', 1500],
      ['mode', 1500],
      ['mark', 1],
      ['estop', 1],
    ]);
    expect(kindCounts([]).size).toBe(0);
  });

  it('hides at first a kind flooding the session, never marks or e-stops', () => {
    expect(shownAtFirst('fault', FLOOD_EVENTS)).toBe(true);
    expect(shownAtFirst('fault', FLOOD_EVENTS + 1)).toBe(false);
    expect(shownAtFirst('mode', 150_000)).toBe(false);
    expect(shownAtFirst('mark', 150_000)).toBe(true);
    expect(shownAtFirst('estop', 150_000)).toBe(true);
  });

  it('lists the positions of the events of the kinds shown, in order', () => {
    const events = flood(30);
    const marks = shownIndices(events, new Set(['mark', 'estop']));
    expect([...marks]).toEqual([1001, 2001]);
    expect(shownIndices(events, new Set(['fault', 'mode', 'mark', 'estop']))).toHaveLength(events.length);
    expect(shownIndices(events, new Set())).toHaveLength(0);
  });

  it('says what is not listed, and where it is', () => {
    const counts = new Map([
      ['mode', 150_001],
      ['mark', 2],
      ['fault', 150_000],
    ]);
    expect(hiddenLine(counts, new Set(['mark']))).toBe(
      '150,001 mode and 150,000 fault events not listed (ticks along the top of the plots); every event is in the downloaded .mcap.',
    );
    expect(hiddenLine(new Map([...counts, ['lease', 3]]), new Set(['mark']))).toMatch(/^150,001 mode, 150,000 fault and 3 lease events/);
    expect(hiddenLine(counts, new Set(['mode', 'mark', 'fault']))).toBe('');
  });

  it('says which kinds are not loaded (no ticks drawn), apart from those hidden', () => {
    const counts = new Map([
      ['mark', 2],
      ['lease', 3],
      ['fault', 150_000],
      ['mode', 150_001],
    ]);
    const loaded = new Set(['mark', 'lease']);
    expect(hiddenLine(counts, new Set(['mark', 'lease']), loaded)).toBe(
      '150,000 fault and 150,001 mode events not loaded (switch a kind on to fetch it); every event is in the downloaded .mcap.',
    );
    expect(hiddenLine(counts, new Set(['mark']), new Set(['mark', 'lease', 'fault']))).toBe(
      '3 lease and 150,000 fault events not listed (ticks along the top of the plots); 150,001 mode events not loaded (switch a kind on to fetch it); every event is in the downloaded .mcap.',
    );
    // Every kind loaded (undefined: all of them) reads as before.
    expect(hiddenLine(counts, new Set(['mark', 'lease']), undefined)).toMatch(/^150,000 fault and 150,001 mode events not listed \(ticks/);
    expect(hiddenLine(counts, new Set(counts.keys()), loaded)).toBe('');
  });

  it('says a kind being fetched is being fetched, not that it is not loaded', () => {
    const counts = new Map([
      ['mark', 2],
      ['fault', 150_000],
      ['mode', 150_001],
    ]);
    expect(hiddenLine(counts, new Set(['mark']), new Set(['mark']), { loading: new Set(['fault']) })).toBe(
      '150,001 mode events not loaded (switch a kind on to fetch it); fault: fetching its 150,000 events…; every event is in the downloaded .mcap.',
    );
  });

  it('says which kinds are too many to load at all', () => {
    const counts = new Map([
      ['mark', 2],
      ['fault', MAX_READ_EVENTS + 1],
      ['mode', MAX_READ_EVENTS],
    ]);
    expect(readable(MAX_READ_EVENTS)).toBe(true);
    expect(readable(MAX_READ_EVENTS + 1)).toBe(false);
    expect(hiddenLine(counts, new Set(['mark']), new Set(['mark']))).toBe(
      '500,000 mode events not loaded (switch a kind on to fetch it); 500,001 fault events too many to load here (open the .mcap in Foxglove for them); every event is in the downloaded .mcap.',
    );
    // Read anyway (a session read whole, without figures): listed or ticked as any other.
    expect(hiddenLine(counts, new Set(['mark']), undefined)).toMatch(/^500,001 fault and 500,000 mode events not listed \(ticks/);
  });
});

describe('a kind too many to read whole, within a zoomed window', () => {
  const counts = new Map([
    ['mark', 2],
    ['fault', 4_320_000],
    ['mode', 150_001],
  ]);
  const loaded = new Set(['mark']);
  const window = { fromS: 600, toS: 660 };

  it('is counted on its toggle with those in view, its window as the clock says it', () => {
    expect(windowLabel(window)).toBe('10:00.0–11:00.0');
    expect(windowLabel({ fromS: 3599.96, toS: 4200 })).toBe('1:00:00.0–1:10:00.0');
    expect(windowCount(4_320_000, 36_000)).toBe('4,320,000 · 36,000 in view');
  });

  it("says which window's events are listed, of how many", () => {
    const windowed = new Map([['fault', { ...window, held: 3001 }]]);
    expect(hiddenLine(counts, new Set(['mark', 'fault']), loaded, { window, windowed })).toBe(
      '150,001 mode events not loaded (switch a kind on to fetch it); fault: the 3,001 events of 10:00.0–11:00.0 listed (of 4,320,000); every event is in the downloaded .mcap.',
    );
    // Never also said too many, nor not loaded.
    expect(hiddenLine(counts, new Set(['mark', 'fault']), loaded, { windowed })).not.toMatch(/too many/);
  });

  it('says that a window short enough lets it be read, and while it is read', () => {
    expect(hiddenLine(counts, new Set(['mark']), loaded, { window })).toBe(
      '150,001 mode events not loaded (switch a kind on to fetch it); 4,320,000 fault events too many to load here (switch one on for those of 10:00.0–11:00.0, or open the .mcap in Foxglove); every event is in the downloaded .mcap.',
    );
    expect(hiddenLine(counts, new Set(['mark']), loaded, { window, loading: new Set(['fault']) })).toBe(
      '150,001 mode events not loaded (switch a kind on to fetch it); fault: fetching the events of 10:00.0–11:00.0…; every event is in the downloaded .mcap.',
    );
  });

  it('reads as before zoomed out', () => {
    const before = hiddenLine(counts, new Set(['mark']), loaded);
    expect(before).toBe(
      '150,001 mode events not loaded (switch a kind on to fetch it); 4,320,000 fault events too many to load here (open the .mcap in Foxglove for them); every event is in the downloaded .mcap.',
    );
    expect(hiddenLine(counts, new Set(['mark']), loaded, { loading: new Set(['fault']) })).toBe(before);
  });
});

describe('the rows in the DOM', () => {
  it('are all of them for a short list', () => {
    expect(rowWindow(4, 0, 500, 34)).toEqual({ from: 0, to: 4 });
    expect(rowWindow(ALL_ROWS, 1000, 500, 34)).toEqual({ from: 0, to: ALL_ROWS });
    expect(rowWindow(0, 0, 500, 34)).toEqual({ from: 0, to: 0 });
  });

  it('are those in view and a few either side for a long one, wherever it is scrolled', () => {
    const n = 300_000;
    const top = rowWindow(n, 0, 340, 34);
    expect(top).toEqual({ from: 0, to: 11 + OVERSCAN_ROWS });
    const mid = rowWindow(n, 34 * 150_000 + 17, 340, 34);
    expect(mid).toEqual({ from: 150_000 - OVERSCAN_ROWS, to: 150_000 + 11 + OVERSCAN_ROWS });
    // Scrolled to the end (or past it, as a shrinking list may be): the last rows.
    for (const scrollTop of [34 * n - 340, 34 * n * 2]) {
      const end = rowWindow(n, scrollTop, 340, 34);
      expect(end.to).toBe(n);
      expect(end.to - end.from).toBeLessThanOrEqual(11 + 2 * OVERSCAN_ROWS);
    }
  });

  it('are a bounded number before the view is laid out', () => {
    const w = rowWindow(300_000, 0, 0, 34);
    expect(w.from).toBe(0);
    expect(w.to).toBe(ALL_ROWS + OVERSCAN_ROWS);
  });
});

describe('the event lines on the plots', () => {
  it("are each kind's times from the session's start, sorted, the key kinds last", () => {
    const events = [ev(3, 'mark'), ev(1, 'fault'), ev(2, 'estop'), ev(0.5, 'fault'), ev(4, 'mode')];
    const t = timesByKind(events, 1e12);
    expect(t.map((k) => k.kind)).toEqual(['fault', 'mode', 'mark', 'estop']);
    expect([...t[0].s]).toEqual([0.5, 1]);
    expect([...t[2].s]).toEqual([3]);
  });

  it('are at most one per pixel column, the first in each, however many events', () => {
    // 150,000 events, 20 ms apart, over 3000 s drawn 1500 px wide: 2 s a column.
    const times = Float64Array.from({ length: 150_000 }, (_, i) => i * 0.02);
    const drawn = markerTimes(times, 0, 3000, 2);
    expect(drawn.length).toBeLessThanOrEqual(1501);
    expect(drawn.length).toBeGreaterThanOrEqual(1499);
    expect(drawn[0]).toBe(0);
    for (let k = 1; k < drawn.length; k++) expect(Math.floor(drawn[k] / 2)).toBe(Math.floor(drawn[k - 1] / 2) + 1);
    // A window shows those in it.
    const zoomed = markerTimes(times, 100, 101, 1 / 1500);
    expect(zoomed).toHaveLength(51);
    expect(zoomed[0]).toBeCloseTo(100, 9);
    expect(zoomed.at(-1)).toBeCloseTo(101, 9);
  });

  it('are every event when they are sparse, none outside the window', () => {
    const times = [1, 5, 5.5, 9];
    expect(markerTimes(times, 0, 10, 0.01)).toEqual([1, 5, 5.5, 9]);
    expect(markerTimes(times, 0, 10, 1)).toEqual([1, 5, 9]);
    expect(markerTimes(times, 2, 8, 0.01)).toEqual([5, 5.5]);
    expect(markerTimes(times, 0, 10, 0)).toEqual([]);
    expect(markerTimes([], 0, 10, 1)).toEqual([]);
  });
});
