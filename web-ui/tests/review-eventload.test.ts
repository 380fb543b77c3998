// Which events the review page reads, by kind (src/review/eventload.ts), and the events API's
// query: against a stand-in for GET /api/sessions/{id}/events?kinds&offset as
// docs/interface.md says it answers.
import { describe, expect, it } from 'vitest';
import { Api } from '../src/api';
import {
  outgrown,
  kindRead,
  kindTotals,
  mergeEvents,
  openKinds,
  openReads,
  refreshReads,
  sameWindow,
  windowRead,
  windowShortEnough,
  WINDOW_READ_S,
  withoutKind,
  zoomWindow,
  type EventRead,
} from '../src/review/eventload';
import { FLOOD_EVENTS, kindCounts, MAX_READ_EVENTS, readable } from '../src/review/events';
import type { SessionEvent } from '../src/types';

const ev = (s: number, kind: string, detail = ''): SessionEvent => ({ t_ns: 1e12 + s * 1e9, kind, detail });

/** The server's answer: the events of the kinds named (every kind for none), in the window
 * if one is given (both ends included), in order, after the first `offset` of those. */
function serve(file: readonly SessionEvent[], r: EventRead): SessionEvent[] {
  const w = r.window;
  const of = file.filter((e) => (!r.kinds.length || r.kinds.includes(e.kind)) && (!w || (e.t_ns >= w.from_ns && e.t_ns <= w.to_ns)));
  return of.slice(r.offset);
}

/** The summary's counts of a file. */
const countsOf = (file: readonly SessionEvent[]) => Object.fromEntries(kindCounts(file));

/** A fault and a mode event every 20 ms over [from, to) s, a mark and an e-stop in the file. */
function flood(from: number, to: number): SessionEvent[] {
  const out: SessionEvent[] = [];
  for (let i = Math.round(from * 50); i < Math.round(to * 50); i++) out.push(ev(i / 50, 'fault', `f${i}`), ev(i / 50, 'mode', `m${i}`));
  return out;
}

/** A page's events: read as the page reads them (eventload's plans), merged. */
class Reader {
  events: readonly SessionEvent[] = [];
  loaded = new Set<string>();
  asked: EventRead[] = [];
  run(file: readonly SessionEvent[], reads: EventRead[]): void {
    for (const r of reads) {
      this.asked.push(r);
      this.events = mergeEvents(this.events, serve(file, r));
      for (const k of r.kinds) this.loaded.add(k);
    }
  }
  open(file: readonly SessionEvent[]): void {
    this.run(file, openReads(countsOf(file)));
  }
  refresh(file: readonly SessionEvent[]): EventRead[] {
    const reads = refreshReads(countsOf(file), kindCounts(this.events), this.loaded);
    this.run(file, reads);
    return reads;
  }
  /** The events held of one kind, as the server sends them. */
  of(kind: string): SessionEvent[] {
    return this.events.filter((e) => e.kind === kind);
  }
}

describe('the kinds read at open', () => {
  it('are the key kinds and every kind not flooding, never a flood', () => {
    const counts = { estop: 1, fault: 150_000, lease: 0, mark: 2, mode: FLOOD_EVENTS + 1, watchdog: FLOOD_EVENTS };
    expect(openKinds(counts)).toEqual(['estop', 'mark', 'watchdog']);
    expect(openReads(counts)).toEqual([{ kinds: ['estop', 'mark', 'watchdog'], offset: 0 }]);
    // Marks and e-stops however many.
    expect(openKinds({ mark: 5000, estop: 2000 })).toEqual(['mark', 'estop']);
  });

  it('are no read at all when none is listed at first (an empty list would ask for every kind)', () => {
    expect(openReads({ fault: 150_000, mode: 150_001 })).toEqual([]);
    expect(openReads({})).toEqual([]);
    expect(openReads({ mark: 0 })).toEqual([]);
  });
});

describe('a refresh of a session still recording', () => {
  it('reads, of each kind read that grew, those after the ones held', () => {
    const held = new Map([
      ['mark', 2],
      ['mode', 40],
      ['fault', 3000],
    ]);
    const loaded = new Set(['mark', 'mode', 'fault']);
    expect(refreshReads({ mark: 2, mode: 45, fault: 3100 }, held, loaded)).toEqual([
      { kinds: ['mode'], offset: 40 },
      { kinds: ['fault'], offset: 3000 },
    ]);
    // Nothing grew (or the figures are behind what is held): no read.
    expect(refreshReads({ mark: 2, mode: 40, fault: 2999 }, held, loaded)).toEqual([]);
  });

  it('reads a kind new to the session if it is listed at first, not a flood not switched on', () => {
    const held = new Map([['mode', 10]]);
    const loaded = new Set(['mode']);
    expect(refreshReads({ mode: 10, mark: 1, lease: 3, fault: 5000 }, held, loaded)).toEqual([
      { kinds: ['mark'], offset: 0 },
      { kinds: ['lease'], offset: 0 },
    ]);
  });

  it('keeps reading a kind read that grows into a flood', () => {
    const held = new Map([['fault', FLOOD_EVENTS - 5]]);
    expect(refreshReads({ fault: FLOOD_EVENTS + 500 }, held, new Set(['fault']))).toEqual([{ kinds: ['fault'], offset: FLOOD_EVENTS - 5 }]);
  });

  it('reads the key kinds first', () => {
    const held = new Map<string, number>();
    const reads = refreshReads({ mode: 3, lease: 1, estop: 1, mark: 1 }, held, new Set());
    expect(reads.map((r) => r.kinds[0])).toEqual(['estop', 'mark', 'mode', 'lease']);
  });

  it('without figures, reads each kind read after those held', () => {
    const held = new Map([
      ['mark', 2],
      ['fault', 7],
    ]);
    expect(refreshReads(undefined, held, new Set(['fault', 'mark']))).toEqual([
      { kinds: ['mark'], offset: 2 },
      { kinds: ['fault'], offset: 7 },
    ]);
    expect(refreshReads(undefined, held, new Set())).toEqual([]);
  });
});

describe('a kind read whole that grows too many', () => {
  it('is read no more, and said outgrown, whether read at open or switched on', () => {
    const loaded = new Set(['mark', 'fault']);
    const held = new Map([
      ['mark', 2],
      ['fault', 900],
    ]);
    const counts = { mark: 3, fault: MAX_READ_EVENTS + 1, mode: 10 };
    expect(outgrown(counts, loaded)).toEqual(['fault']);
    expect(outgrown({ mark: 3, fault: MAX_READ_EVENTS }, loaded)).toEqual([]);
    expect(outgrown(undefined, loaded)).toEqual([]);
    expect(refreshReads(counts, held, loaded)).toEqual([
      { kinds: ['mark'], offset: 2 },
      { kinds: ['mode'], offset: 0 },
    ]);
    // Nor read at open, were it a key kind.
    expect(openKinds({ mark: MAX_READ_EVENTS + 1, estop: 1 })).toEqual(['estop']);
  });
});

describe('the events read, merged', () => {
  it('are in time order, stable: same-time events keep the order they were read in', () => {
    const held = [ev(1, 'mark', 'a'), ev(3, 'estop'), ev(5, 'mark', 'b')];
    const added = [ev(0, 'fault', '0'), ev(3, 'fault', '3a'), ev(3, 'fault', '3b'), ev(6, 'fault', '6')];
    const m = mergeEvents(held, added);
    expect(m.map((e) => `${e.kind}${e.detail}`)).toEqual(['fault0', 'marka', 'estop', 'fault3a', 'fault3b', 'markb', 'fault6']);
    // The objects held are kept (the list keeps their rows).
    expect(m[1]).toBe(held[0]);
  });

  it('are those held, the same array, when nothing is added; an answer out of order is sorted', () => {
    const held = [ev(1, 'mark')];
    expect(mergeEvents(held, [])).toBe(held);
    const m = mergeEvents([], [ev(2, 'a', 'x'), ev(1, 'b'), ev(2, 'a', 'y')]);
    expect(m.map((e) => e.detail || e.kind)).toEqual(['b', 'x', 'y']);
  });
});

describe('reading a flood by kind, as the page does', () => {
  it('opens without the flood, reads it when switched on, then each kind after those held', () => {
    // A session still recording: 30 s of a fault flapping, marks and an e-stop among them.
    let file = [...flood(0, 30), ev(10, 'mark', 'seam'), ev(20, 'estop'), ev(0.5, 'lease')].sort((a, b) => a.t_ns - b.t_ns);
    const page = new Reader();
    page.open(file);
    expect(page.asked).toEqual([{ kinds: ['lease', 'mark', 'estop'], offset: 0 }]);
    expect(page.events.map((e) => e.kind)).toEqual(['lease', 'mark', 'estop']);

    // The operator switches the faults on: all of them, nothing else.
    page.run(file, [kindRead('fault', kindCounts(page.events))]);
    expect(page.asked.at(-1)).toEqual({ kinds: ['fault'], offset: 0 });
    expect(page.of('fault')).toEqual(file.filter((e) => e.kind === 'fault'));

    // The file grows: more of everything, and a kind new to it.
    file = [...file, ...flood(30, 40), ev(35, 'mark', 'pit'), ev(36, 'watchdog')].sort((a, b) => a.t_ns - b.t_ns);
    const reads = page.refresh(file);
    expect(reads).toEqual([
      { kinds: ['mark'], offset: 1 },
      { kinds: ['fault'], offset: 1500 },
      { kinds: ['watchdog'], offset: 0 },
    ]);
    // Of each kind read, every event once, in the server's order; the mode flood not read.
    for (const kind of ['fault', 'mark', 'estop', 'lease', 'watchdog']) expect(page.of(kind)).toEqual(file.filter((e) => e.kind === kind));
    expect(page.of('mode')).toEqual([]);
    for (let i = 1; i < page.events.length; i++) expect(page.events[i].t_ns).toBeGreaterThanOrEqual(page.events[i - 1].t_ns);
    // Nothing more written: nothing read.
    expect(page.refresh(file)).toEqual([]);
  });
});

describe('the counts of each kind', () => {
  it("are the summary's, or those held when more, in the toggles' order first", () => {
    const held = new Map([
      ['mark', 3],
      ['estop', 1],
    ]);
    const t = kindTotals({ estop: 1, fault: 150_000, lease: 0, mark: 2, mode: 150_001 }, held);
    expect([...t]).toEqual([
      ['mark', 3],
      ['estop', 1],
      ['fault', 150_000],
      ['mode', 150_001],
    ]);
    expect([...kindTotals({ fault: 9, mark: 1 }, new Map([['mark', 1]]), ['fault', 'gone'])]).toEqual([
      ['fault', 9],
      ['mark', 1],
    ]);
    expect([...kindTotals(undefined, held)]).toEqual([...held]);
  });
});

describe('the events API', () => {
  it('asks for kinds and an offset, every kind without a list', async () => {
    const urls: string[] = [];
    const api = new Api('t', async (input) => {
      urls.push(input);
      return new Response('[]', { status: 200 });
    });
    await api.sessionEvents('s 1');
    await api.sessionEvents('s 1', 40);
    await api.sessionEvents('s 1', 0, ['mark', 'estop']);
    await api.sessionEvents('s 1', 1500, ['fault']);
    await api.sessionEvents('s 1', 0, []);
    await api.sessionEvents('s 1', 0, ['fault'], { from_ns: 1_767_226_200_000_000_000, to_ns: 1_767_226_260_000_000_000 });
    await api.sessionEvents('s 1', 7, ['fault'], { from_ns: 5, to_ns: 9 });
    expect(urls).toEqual([
      '/api/sessions/s%201/events',
      '/api/sessions/s%201/events?offset=40',
      '/api/sessions/s%201/events?kinds=mark%2Cestop',
      '/api/sessions/s%201/events?kinds=fault&offset=1500',
      '/api/sessions/s%201/events',
      '/api/sessions/s%201/events?kinds=fault&from_ns=1767226200000000000&to_ns=1767226260000000000',
      '/api/sessions/s%201/events?kinds=fault&from_ns=5&to_ns=9&offset=7',
    ]);
  });
});

describe('a kind too many to read whole, within a zoomed window', () => {
  it('is read only within a window of at most WINDOW_READ_S', () => {
    expect(WINDOW_READ_S).toBe(600);
    expect(windowShortEnough(undefined)).toBe(false);
    expect(windowShortEnough({ min: 600, max: 660 })).toBe(true);
    expect(windowShortEnough({ min: 0, max: 600 })).toBe(true);
    expect(windowShortEnough({ min: 0, max: 600.001 })).toBe(false);
    expect(windowShortEnough({ min: 0, max: 1800 })).toBe(false);
    expect(windowShortEnough({ min: 10, max: 5 })).toBe(false);
    expect(windowShortEnough({ min: NaN, max: 5 })).toBe(false);
  });

  it("reads the zoom's window in log time, whole ns rounded outward", () => {
    // 1e12 ns holds halves of a ns exactly: the start is floored, the end ceiled.
    expect(zoomWindow({ min: 10.0000000005, max: 20.0000000005 }, 1e12)).toEqual({ from_ns: 1_010_000_000_000, to_ns: 1_020_000_000_001 });
    const origin = 1_767_225_600_000_000_000;
    const w = zoomWindow({ min: 600, max: 660 }, origin)!;
    expect(w).toEqual({ from_ns: origin + 600e9, to_ns: origin + 660e9 });
    expect(Number.isInteger(w.from_ns) && Number.isInteger(w.to_ns)).toBe(true);
    expect(zoomWindow({ min: 0, max: 601 }, origin)).toBeUndefined();
    expect(zoomWindow(undefined, origin)).toBeUndefined();
    expect(windowRead('fault', { min: 600, max: 660 }, origin)).toEqual({ kinds: ['fault'], offset: 0, window: w });
    expect(windowRead('fault', { min: 0, max: 3600 }, origin)).toBeUndefined();
  });

  it('tells windows apart, and drops a kind from the events held', () => {
    expect(sameWindow({ from_ns: 1, to_ns: 2 }, { from_ns: 1, to_ns: 2 })).toBe(true);
    expect(sameWindow({ from_ns: 1, to_ns: 2 }, { from_ns: 1, to_ns: 3 })).toBe(false);
    expect(sameWindow(undefined, { from_ns: 1, to_ns: 2 })).toBe(false);
    expect(sameWindow({ from_ns: NaN, to_ns: NaN }, { from_ns: NaN, to_ns: NaN })).toBe(false);
    const held = [ev(1, 'mark'), ev(2, 'fault'), ev(3, 'mode'), ev(4, 'fault')];
    expect(withoutKind(held, 'fault')).toEqual([held[0], held[2]]);
    expect(withoutKind(held, 'lease')).toBe(held);
  });

  it("holds the window's events only: another window's replace them, and a refresh never asks the kind over the whole session", () => {
    // A fault and a mode event every 20 ms for 20 min, marks; the figures count a day of faults.
    const file = mergeEvents(flood(0, 1200), [ev(600, 'mark', 'a'), ev(630, 'mark', 'b'), ev(1000, 'mark', 'c')]);
    const counts = { ...countsOf(file), fault: MAX_READ_EVENTS * 8 };
    expect(readable(counts.fault)).toBe(false);
    const r = new Reader();
    r.run(file, openReads(counts));
    expect(r.asked.flatMap((a) => a.kinds)).toEqual(['mark']);
    const inWindow = (a: number, b: number) => file.filter((e) => e.kind === 'fault' && e.t_ns >= 1e12 + a * 1e9 && e.t_ns <= 1e12 + b * 1e9);
    // Zoomed into 10:00-11:00: the faults of that minute, both ends included.
    const read = (zoom: { min: number; max: number }) => {
      const w = windowRead('fault', zoom, 1e12)!;
      r.events = mergeEvents(withoutKind(r.events, 'fault'), serve(file, w));
    };
    read({ min: 600, max: 660 });
    expect(r.of('fault')).toEqual(inWindow(600, 660));
    expect(r.of('fault').length).toBe(60 * 50 + 1);
    expect(r.of('mark').length).toBe(3);
    // Another window: those of the first are gone.
    read({ min: 900.5, max: 1000 });
    expect(r.of('fault')).toEqual(inWindow(900.5, 1000));
    expect(r.of('fault').some((e) => e.t_ns < 1e12 + 900e9)).toBe(false);
    for (let i = 1; i < r.events.length; i++) expect(r.events[i].t_ns).toBeGreaterThanOrEqual(r.events[i - 1].t_ns);
    // A refresh (the figures grew) reads the marks after those held, never the faults held
    // within a window, even were they counted read.
    const grown = { ...counts, mark: 5, fault: counts.fault + 100 };
    const reads = refreshReads(grown, kindCounts(r.events), new Set([...r.loaded, 'fault']), new Set(['fault']));
    expect(reads).toEqual([{ kinds: ['mark'], offset: 3 }]);
    expect(refreshReads(undefined, kindCounts(r.events), new Set(['mark', 'fault']), new Set(['fault']))).toEqual([{ kinds: ['mark'], offset: 3 }]);
  });
});
