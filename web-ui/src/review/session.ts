// One session (`/sessions/{id}`): the live page's path view replaying the chain at the cursor
// (traces up to it: front solid blue, followers dashed red; marks at their place), a time
// slider, play/pause, speed 1x-64x, step to the previous/next state, the synced plots, the
// event list (a click seeks; windowed, a toggle per kind: eventlist.ts), the summary's
// figures, its mission with links to the previous and the next part, the downloads (the .mcap
// and a Foxglove layout) and how to open them in Foxglove. The overview is the decimated whole session (max_points=2000); a window selected
// on a plot, a step in a decimated stretch, and the stretch about to be played while playing
// fetch that window at full resolution (the zoom's window in a slot of its own, so a step or
// playback does not replace it). The events are read by kind (eventload.ts): at open those
// listed at first, a kind flooding the session only once its toggle is switched on, a kind too
// many to read whole only within a zoomed window short enough, once switched on. A session
// still recording is read again every 5 s: what it wrote since, read only when the server's
// list says it wrote something.
import type { Api } from '../api';
import { ApiError } from '../api';
import { DEFAULT_GEOMETRY, type MarkAnswer, type SessionEvent, type SessionInfo, type SessionStats, type Track } from '../types';
import type { Banners } from '../view/banners';
import { PathView } from '../view/path';
import { PlaybackClock, SPEEDS } from './clock';
import {
  appendTrack,
  DEFAULT_MAX_POINTS,
  detailMaxPoints,
  fullResolutionAt,
  mergeTrack,
  needsDetail,
  playbackWindow,
  rowCount,
  stepIndex,
  tailQuery,
} from './columns';
import {
  kindRead,
  kindTotals,
  mergeEvents,
  openReads,
  outgrown,
  refreshReads,
  sameWindow,
  windowRead,
  withoutKind,
  zoomWindow,
  type EventRead,
  type NsWindow,
} from './eventload';
import { EventList } from './eventlist';
import { kindCounts, readable, type WindowHeld } from './events';
import { ReviewPlots } from './plots';
import { ReplayModel, trackBox } from './replay';
import { chainLinks, formatClock, formatDuration, formatMetres, robotOfId, type ChainLinks } from './sessions';

const DEG = 180 / Math.PI;
/** A step in a decimated stretch first fetches this much either side at full resolution, s. */
const STEP_WINDOW_S = 10;
/** A window selected waits this long for the next one before it is fetched, ms. */
const DETAIL_DEBOUNCE_MS = 200;
/** A session still recording is read again this often, ms. */
const RECORDING_REFRESH_MS = 5000;
/** After a failed fetch ahead of the playhead, the next waits this long, ms. */
const PREFETCH_RETRY_MS = 5000;

/** A window of the track fetched at full resolution for one of its two users: the plots' zoom,
 * or the cursor (a step, the stretch about to be played). Each has its own, so that a step or
 * playback never replaces the window the plots are zoomed into. */
interface DetailSlot {
  track: Track | undefined;
  /** Counts the fetches asked for: an answer that is not the newest one's is dropped. */
  seq: number;
  busy: boolean;
  /** Gives up the fetch under way (a newer one replaces it). */
  abort?: AbortController;
}

/** A controller for one read that the page's own `reads` also ends (the page gone). */
function readAbort(reads: AbortController): AbortController {
  const one = new AbortController();
  if (reads.signal.aborted) one.abort();
  else reads.signal.addEventListener('abort', () => one.abort(), { once: true, signal: one.signal });
  return one;
}

function el<K extends keyof HTMLElementTagNameMap>(tag: K, cls?: string, text?: string): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

function button(text: string, cls = '', title = ''): HTMLButtonElement {
  const b = el('button', cls, text);
  b.type = 'button';
  if (title) b.title = title;
  return b;
}

/** One line on opening the file in Foxglove. */
export function foxgloveHint(robot: string): string {
  return `Open the downloaded .mcap in Foxglove (https://app.foxglove.dev or Foxglove desktop, File > Open), then import the layout (Layout menu → Import from file): the 3D panel shows the chain from /robot/${robot}/tf and /robot/${robot}/scene, with the joint and command plots and the event log.`;
}

const noEndpoint = (e: unknown) => e instanceof ApiError && e.missing && /no endpoint/i.test(e.message);

/** A count as people read it: 150,000. */
const count = (n: number) => n.toLocaleString('en-US');

/** A promise's outcome, as Promise.allSettled gives it. */
const settle = <T>(p: Promise<T>): Promise<PromiseSettledResult<T>> => Promise.allSettled([p]).then(([r]) => r);

/** Whether the server flushed anything into the session's file between two reads of its list. */
const wroteSince = (a: SessionInfo, b: SessionInfo) => a.messages !== b.messages || a.bytes !== b.bytes || a.end_ns !== b.end_ns;

/** Reads of events a view remembers for the tests (a recording open for a day refreshes
 * some 17,000 times). */
const QUERIES_NOTED = 200;

export class SessionView {
  readonly root: HTMLElement;
  private readonly canvas: HTMLCanvasElement;
  private path: PathView | undefined;
  private plots: ReviewPlots | undefined;
  private readonly model: ReplayModel;
  private clock = new PlaybackClock(0);
  private overview: Track | undefined;
  private readonly zoomDetail: DetailSlot = { track: undefined, seq: 0, busy: false };
  private readonly cursorDetail: DetailSlot = { track: undefined, seq: 0, busy: false };
  /** The window the plots are zoomed into, s (undefined: the whole session). */
  private zoomRange: { min: number; max: number } | undefined;
  private merged: Track | undefined;
  private events: readonly SessionEvent[] = [];
  /** The kinds whose events are read (all those of the session up to the last read). */
  private loaded = new Set<string>();
  /** The kinds being read after their toggle was switched on (or, held within a window,
   * being read for a new one). */
  private kindsLoading = new Set<string>();
  /** The kinds too many to read whole switched on (eventload.ts windowRead): held only within
   * the zoomed window while it is short enough, never in `loaded`. Each with its newest read
   * asked for (the window, ns and s, and a number: an answer of an older one is dropped) and
   * whether its events held are that window's. */
  private readonly windowKinds = new Map<
    string,
    { seq: number; window: NsWindow; fromS: number; toS: number; held: boolean; abort?: AbortController }
  >();
  private windowSeq = 0;
  /** Whether the events were read once (at open), and whether that read was of every kind
   * (without figures to say which kinds there are). */
  private eventsOpened = false;
  private allKinds = false;
  /** The reads of events, one after another (each starts after those held by the last). */
  private eventReads: Promise<unknown> = Promise.resolve();
  /** The last reads of events asked for (tests): their kinds and offset, 'all' for every
   * kind; at most QUERIES_NOTED of them. */
  readonly eventQueries: string[] = [];
  private summary: SessionStats | undefined;
  /** Its entry in GET /api/sessions (mission, part, previous), and its neighbours. */
  private info: SessionInfo | undefined;
  private links: ChainLinks = { previous: undefined, next: undefined };
  private refreshTimer: ReturnType<typeof setTimeout> | undefined;
  /** Reads still due after the session stopped recording (one: the list may have been read
   * a moment before the next part opened). */
  private followUps = 0;
  private loading = false;
  /** No fetch ahead of the playhead before this (performance.now ms) after one failed. */
  private prefetchAfter = 0;
  private originNs = 0;
  private endS = 0;
  private dirty = true;
  private raf = 0;
  /** The steps asked for, run one after another. */
  private steps: Promise<void> = Promise.resolve();
  private detailTimer: ReturnType<typeof setTimeout> | undefined;
  private destroyed = false;
  /** Ends every read of the page once it is left (a read of 150,000 events stops downloading). */
  private readonly reads = new AbortController();
  /** Times a detail window was fetched (tests and figures), and of them ahead of the playhead. */
  detailFetches = 0;
  aheadFetches = 0;
  lastDetailQuery: { from_ns: number; to_ns: number; max_points: number } | undefined;
  private readonly el: {
    fox: HTMLElement;
    title: HTMLElement;
    mission: HTMLElement;
    figures: HTMLElement;
    slider: HTMLInputElement;
    play: HTMLButtonElement;
    speed: HTMLSelectElement;
    time: HTMLElement;
    mode: HTMLElement;
    res: HTMLElement;
    win: HTMLElement;
    reset: HTMLButtonElement;
    plots: HTMLElement;
    status: HTMLElement;
    follow: HTMLButtonElement;
    reload: HTMLButtonElement;
  };
  private readonly onKey = (e: KeyboardEvent) => this.key(e);
  /** Space must not also click the focused button on its keyup (play would toggle twice). */
  private readonly onKeyUp = (e: KeyboardEvent) => {
    if (e.code === 'Space' && (e.target as HTMLElement | null)?.tagName === 'BUTTON') e.preventDefault();
  };
  private readonly eventList: EventList;

  constructor(
    private readonly api: Api,
    private readonly banners: Banners,
    readonly id: string,
    /** Opens another session (the previous or next part) in this page. */
    private readonly open: (id: string) => void = (other) => location.assign(`/sessions/${encodeURIComponent(other)}`),
  ) {
    this.model = new ReplayModel(id);
    this.root = el('section', 'session-view');
    this.root.dataset.session = id;

    const head = el('div', 'session-head');
    const title = el('h1', 'session-title', id);
    const mission = el('p', 'session-mission');
    mission.id = 'session-mission';
    const figures = el('dl', 'figures');
    figures.id = 'session-figures';
    const side = el('div', 'session-actions');
    const download = button('Download .mcap', 'download', 'the session file, for Foxglove or msmr-server log');
    download.id = 'download';
    download.addEventListener('click', () => void this.download());
    const layout = button('Foxglove layout', 'download layout', 'a Foxglove layout for this robot (JSON): the chain in 3D, the joint and command plots, the event log');
    layout.id = 'download-layout';
    layout.addEventListener('click', () => void this.downloadLayout());
    const reload = button('Reload', 'subtle hidden', 'this session is still recording: fetch what was written since');
    // What was written since, as the automatic refresh does: the zoom, its detail and the camera stay.
    reload.addEventListener('click', () => void this.load(true));
    const fox = el('p', 'hint foxglove');
    fox.id = 'foxglove-hint';
    fox.textContent = foxgloveHint(robotOfId(id));
    side.append(download, layout, reload, fox);
    head.append(title, mission, figures, side);

    const main = el('div', 'session-main');
    const pv = el('section', 'pathview review-path');
    this.canvas = el('canvas');
    this.canvas.id = 'review-path';
    this.canvas.dataset.testid = 'review-path';
    const tools = el('div', 'view-tools');
    const follow = button('Follow', 'toggle', 'keep the front module centred');
    follow.setAttribute('aria-pressed', 'false');
    const fit = button('Fit', '', 'the whole path');
    const zin = button('+');
    zin.setAttribute('aria-label', 'zoom in');
    const zout = button('−');
    zout.setAttribute('aria-label', 'zoom out');
    tools.append(follow, fit, zin, zout);
    const legend = el('div', 'view-legend');
    legend.append(el('span', 'lg-front', 'front'), el('span', 'lg-follow', 'followers'), el('span', 'lg-mark', 'marks'));
    const status = el('div', 'review-status');
    pv.append(this.canvas, tools, legend, status);
    this.eventList = new EventList(
      (s) => this.seek(s),
      (shown) => this.plots?.setShownKinds(shown),
      (kind) => void this.loadKind(kind),
      (kind) => this.dropWindow(kind),
    );
    main.append(pv, this.eventList.root);

    const transport = el('div', 'transport');
    const play = button('▶ Play', 'play', 'play / pause (Space)');
    play.id = 'play';
    const speed = el('select');
    speed.id = 'speed';
    speed.title = 'playback speed';
    for (const s of SPEEDS) speed.append(new Option(`${s}x`, String(s)));
    const prev = button('◀ Step', '', 'previous state (←)');
    prev.id = 'step-prev';
    const next = button('Step ▶', '', 'next state (→)');
    next.id = 'step-next';
    const slider = el('input');
    slider.type = 'range';
    slider.id = 'time-slider';
    slider.min = '0';
    slider.max = '0';
    slider.step = 'any';
    slider.value = '0';
    slider.setAttribute('aria-label', 'session time');
    const time = el('span', 'time-readout', '—');
    time.id = 'time-readout';
    const mode = el('span', 'pill');
    mode.id = 'cursor-mode';
    const res = el('span', 'hint');
    res.id = 'resolution';
    const win = el('span', 'hint');
    win.id = 'zoom-window';
    const around = button('±30 s', 'subtle', 'zoom the plots to a minute around the cursor, at full resolution');
    around.id = 'zoom-around';
    const reset = button('Whole session', 'subtle hidden', 'zoom the plots out (or double-click a plot)');
    transport.append(play, speed, prev, next, slider, time, mode, around, res, win, reset);

    const plots = el('div', 'review-plots');
    plots.id = 'review-plots';
    const hint = el('p', 'hint', 'Plots: drag across a plot to zoom into a time window (fetched at full resolution), double-click to zoom out, click to move the cursor there.');
    this.root.append(head, main, transport, hint, plots);
    this.el = { fox, title, mission, figures, slider, play, speed, time, mode, res, win, reset, plots, status, follow, reload };

    play.addEventListener('click', () => {
      this.clock.toggle(performance.now());
      this.dirty = true;
    });
    speed.addEventListener('change', () => this.clock.setSpeed(Number(speed.value), performance.now()));
    prev.addEventListener('click', () => void this.step(-1));
    next.addEventListener('click', () => void this.step(1));
    slider.addEventListener('input', () => this.seek(Number(slider.value)));
    reset.addEventListener('click', () => this.zoom(null));
    around.addEventListener('click', () => {
      const t = this.time;
      this.zoom({ min: Math.max(0, t - 30), max: Math.min(this.endS, t + 30) });
    });
    follow.addEventListener('click', () => {
      const on = !this.path?.follow;
      this.path?.setFollow(on);
      follow.classList.toggle('on', on);
      follow.setAttribute('aria-pressed', String(on));
    });
    fit.addEventListener('click', () => this.fitPath());
    zin.addEventListener('click', () => this.path?.zoom(1.5));
    zout.addEventListener('click', () => this.path?.zoom(1 / 1.5));
    window.addEventListener('keydown', this.onKey);
    window.addEventListener('keyup', this.onKeyUp);
  }

  /** After the root is in the document (the canvas needs a size). */
  mount(): void {
    this.path = new PathView(this.canvas, DEFAULT_GEOMETRY);
    this.path.setFollow(false);
    this.path.setTraceSeconds(1e7);
    this.path.onFollowChange = (on) => {
      this.el.follow.classList.toggle('on', on);
      this.el.follow.setAttribute('aria-pressed', String(on));
    };
    this.plots = new ReviewPlots(this.el.plots, {
      seek: (s) => this.seek(s),
      zoom: (r) => this.zoom(r),
    });
    const loop = () => {
      this.raf = requestAnimationFrame(loop);
      this.frame();
    };
    this.raf = requestAnimationFrame(loop);
    void this.load();
  }

  destroy(): void {
    this.destroyed = true;
    this.reads.abort();
    cancelAnimationFrame(this.raf);
    this.path?.destroy();
    this.eventList.destroy();
    // uPlot holds every plot in its cursor-sync group until it is destroyed.
    this.plots?.destroy();
    this.plots = undefined;
    window.removeEventListener('keydown', this.onKey);
    window.removeEventListener('keyup', this.onKeyUp);
    if (this.detailTimer) clearTimeout(this.detailTimer);
    if (this.refreshTimer) clearTimeout(this.refreshTimer);
  }

  // --- loading --------------------------------------------------------------------------

  /** Reads the session: its figures, overview, events and list entry (mission, parts). A
   * refresh (a session still recording, every 5 s) keeps the view as it is: the cursor (one
   * resting at the end follows the end), the window at full resolution, the camera, and the
   * event list's scroll, kinds switched on and rows (events read are merged in). */
  async load(refresh = false): Promise<void> {
    if (this.loading) return;
    this.loading = true;
    try {
      await this.read(refresh);
    } finally {
      this.loading = false;
      this.scheduleRefresh();
    }
  }

  /** Whether the session is still being written. */
  get recording(): boolean {
    if (this.summary) return this.summary.recording;
    if (this.info) return this.info.end_ns === null;
    return this.overview?.end_ns === null;
  }

  private scheduleRefresh(): void {
    if (this.refreshTimer) clearTimeout(this.refreshTimer);
    this.refreshTimer = undefined;
    if (this.destroyed) return;
    if (this.recording) this.followUps = 1;
    else if (this.followUps > 0) this.followUps--;
    else return;
    this.refreshTimer = setTimeout(() => void this.load(true), RECORDING_REFRESH_MS);
  }

  private async read(refresh: boolean): Promise<void> {
    if (refresh && this.overview) await this.readChanges();
    else await this.readAll(refresh);
  }

  /** Everything at once: the figures, the overview, the events and the list entry. */
  private async readAll(refresh: boolean): Promise<void> {
    const id = this.id;
    if (!refresh) this.setStatus('Loading the session…');
    // The events once the figures say which kinds there are (and how many of each).
    const signal = this.reads.signal;
    const sumRead = settle(this.api.sessionSummary(id, signal));
    const eventsRead = sumRead.then((sum) => this.syncEvents(sum.status === 'fulfilled' ? sum.value : undefined));
    const [sum, track, list] = await Promise.all([
      sumRead,
      settle(this.api.sessionTrack(id, { max_points: DEFAULT_MAX_POINTS }, signal)),
      settle(this.api.sessions(signal)),
    ]);
    await eventsRead;
    if (this.destroyed) return;
    this.applyList(list);
    this.applySummary(sum);
    this.renderMission();
    if (track.status === 'rejected') {
      this.reportMissing('track', track.reason, 'the replay and the plots');
      this.renderFigures();
      // A refresh that failed keeps what was shown.
      if (refresh && this.overview) return;
      this.setStatus(
        noEndpoint(track.reason)
          ? 'This server cannot replay sessions yet (no GET /api/sessions/{id}/track). Download the file and open it in Foxglove.'
          : `No track: ${(track.reason as Error).message}`,
      );
      this.renderEvents();
      return;
    }
    this.applyTrack(track.value, refresh);
    this.show(refresh);
  }

  /** A refresh of a session still recording: what it wrote since, each part read only when
   * the figure that tells of it moved, since the server reads a recording file from its start
   * for each of the summary, the track and the events. First the list (the server keeps it in
   * memory; it also tells when a next part opened): no new message, nothing more. Then the
   * figures; then the states after the overview's last row if there are more states, and, of
   * each kind read that the figures count more of, the events after those held. */
  private async readChanges(): Promise<void> {
    const id = this.id;
    const before = { info: this.info, summary: this.summary };
    const list = await settle(this.api.sessions(this.reads.signal));
    if (this.destroyed) return;
    this.applyList(list);
    this.renderMission();
    if (before.info && this.info && !wroteSince(before.info, this.info)) return;
    const sum = await settle(this.api.sessionSummary(id, this.reads.signal));
    if (this.destroyed) return;
    this.applySummary(sum);
    const now = sum.status === 'fulfilled' ? sum.value : undefined;
    const was = before.summary;
    // Without figures to compare, the track is read; the events of each kind the figures
    // count more of are read (eventload.ts).
    const statesAdded = !now || !was || now.states !== was.states || now.recording !== was.recording;
    const trackRead = statesAdded ? settle(this.readTrack()) : undefined;
    const eventsRead = this.syncEvents(now);
    const [track] = [await trackRead, await eventsRead];
    if (this.destroyed) return;
    if (track?.status === 'rejected') this.reportMissing('track', track.reason, 'the replay and the plots');
    else if (track) this.applyTrack(track.value, true);
    this.show(true);
  }

  /** The states a recording session wrote since the overview was read, appended to it; the
   * whole session again once it stopped recording (as it opens from now on) or when the
   * overview outgrew its budget. */
  private async readTrack(): Promise<Track> {
    const ov = this.overview!;
    const s = this.summary;
    const spanNs = s ? s.start_ns + s.duration_s * 1e9 - (ov.t_ns.at(-1) ?? ov.start_ns) : 0;
    const q = s?.recording ? tailQuery(ov, spanNs) : undefined;
    if (!q) return this.api.sessionTrack(this.id, { max_points: DEFAULT_MAX_POINTS }, this.reads.signal);
    return appendTrack(ov, await this.api.sessionTrack(this.id, q, this.reads.signal));
  }

  /** Runs reads of events one after another, after those asked for before: each read's
   * offset is what is held when it starts. */
  private queueEvents<T>(task: () => Promise<T>): Promise<T> {
    const run = this.eventReads.then(task, task);
    this.eventReads = run.catch(() => undefined);
    return run;
  }

  /** Brings the events up to the figures `now` (undefined: they could not be read): at open
   * the kinds listed at first (every kind without figures), then each kind read, or new and
   * listed at first, that the figures count more of, after those held (without figures:
   * each kind read after those held, or all again if the page never had figures). A read
   * that fails is said in a banner; those before it are kept. */
  private syncEvents(now: SessionStats | undefined): Promise<void> {
    return this.queueEvents(async () => {
      const counts = now?.events;
      if (!counts && (!this.eventsOpened || this.allKinds)) return this.readAllKinds();
      const gone = outgrown(counts, this.loaded);
      for (const kind of gone) {
        this.loaded.delete(kind);
        this.events = withoutKind(this.events, kind);
      }
      if (gone.length) this.eventsChanged();
      const reads =
        counts && !this.eventsOpened
          ? openReads(counts)
          : refreshReads(counts, kindCounts(this.events), this.loaded, new Set(this.windowKinds.keys()));
      await this.readEventsBy(reads);
      this.eventsOpened = true;
      this.allKinds = false;
    });
  }

  private noteQuery(query: string): void {
    this.eventQueries.push(query);
    if (this.eventQueries.length > QUERIES_NOTED) this.eventQueries.shift();
  }

  /** Every event of the session (without figures to say which kinds there are). */
  private async readAllKinds(): Promise<void> {
    // Once every event was read (a prefix of the session's list: a file only grows, its events
    // in order), a refresh still without figures reads on after those held.
    const on = this.allKinds && this.eventsOpened && this.windowKinds.size === 0;
    const offset = on ? this.events.length : 0;
    this.noteQuery(`all@${offset}`);
    try {
      const got = await this.api.sessionEvents(this.id, offset, undefined, undefined, this.reads.signal);
      if (this.destroyed) return;
      this.events = mergeEvents(on ? this.events : [], Array.isArray(got) ? got : []);
      this.loaded = new Set(kindCounts(this.events).keys());
      this.eventsOpened = this.allKinds = true;
      this.banners.clear('events');
    } catch (e) {
      this.reportMissing('events', e, 'the event list and marks');
    }
  }

  /** These reads, one after another, each merged into the events held and its kinds then
   * read; stops at the first that fails (a banner says so). */
  private async readEventsBy(reads: EventRead[]): Promise<void> {
    for (const r of reads) {
      this.noteQuery(`${r.kinds.join(',')}@${r.offset}`);
      try {
        const got = await this.api.sessionEvents(this.id, r.offset, r.kinds, undefined, this.reads.signal);
        if (this.destroyed) return;
        this.events = mergeEvents(this.events, Array.isArray(got) ? got : []);
        for (const k of r.kinds) this.loaded.add(k);
      } catch (e) {
        this.reportMissing('events', e, 'the event list and marks');
        return;
      }
    }
    if (reads.length) this.banners.clear('events');
  }

  /** Reads a kind switched on in the list (a flood, not read at open), then lists it and
   * draws it; its toggle says it is loading meanwhile, and is off again if the read fails. */
  private async loadKind(kind: string): Promise<void> {
    // (Each early return draws the list again: the toggle's choice is undone, visibly.)
    if (this.loaded.has(kind) || this.kindsLoading.has(kind)) return this.renderEvents();
    if (!readable(kindTotals(this.summary?.events, kindCounts(this.events)).get(kind) ?? 0)) return this.loadWindow(kind);
    this.kindsLoading.add(kind);
    this.renderEvents();
    try {
      await this.queueEvents(async () => {
        if (!this.loaded.has(kind)) await this.readEventsBy([kindRead(kind, kindCounts(this.events))]);
      });
    } finally {
      this.kindsLoading.delete(kind);
    }
    this.eventsChanged();
  }

  /** Draws the events held again: the plots' lines, the marks, the list. */
  private eventsChanged(): void {
    if (this.destroyed) return;
    if (this.merged) this.plots?.setData(this.merged, this.originNs, { min: 0, max: this.endS }, this.events);
    this.path?.setMarks(this.marks());
    this.renderEvents();
    this.dirty = true;
  }

  /** A kind too many to read whole switched on: its events of the zoomed window (if it is
   * short enough: the toggle takes no click otherwise). */
  private loadWindow(kind: string): void {
    if (this.windowKinds.has(kind) || !zoomWindow(this.zoomRange, this.originNs)) return this.renderEvents();
    this.windowKinds.set(kind, { seq: 0, window: { from_ns: NaN, to_ns: NaN }, fromS: NaN, toS: NaN, held: false });
    if (!this.syncWindows()) this.renderEvents();
  }

  /** Brings each kind held within a window to the zoom: one of another window short enough
   * drops its events and reads those of the new window (reads run one after another, and one
   * asked for before a newer window is dropped, so the last window's is the one kept); zoomed
   * out (or too long a window), the kind is dropped and off. Whether anything changed (the
   * events were drawn again). */
  private syncWindows(): boolean {
    let changed = false;
    for (const [kind, held] of [...this.windowKinds]) {
      const r = windowRead(kind, this.zoomRange, this.originNs);
      // Held, or being read, for this very window.
      if (r && sameWindow(held.window, r.window)) continue;
      changed = true;
      // The read of the window left (if under way) is given up: its answer would be dropped.
      held.abort?.abort();
      this.events = withoutKind(this.events, kind);
      if (!r || !this.zoomRange) {
        this.windowKinds.delete(kind);
        this.kindsLoading.delete(kind);
        continue;
      }
      const seq = ++this.windowSeq;
      this.windowKinds.set(kind, {
        seq,
        window: r.window!,
        fromS: this.zoomRange.min,
        toS: this.zoomRange.max,
        held: false,
        abort: readAbort(this.reads),
      });
      this.kindsLoading.add(kind);
      void this.queueEvents(() => this.readWindow(kind, r, seq));
    }
    if (changed) this.eventsChanged();
    return changed;
  }

  /** One read of a kind within a window (windowRead), unless a newer one was asked for
   * before it began or before its answer came (then nothing of it is kept). A read that fails
   * is said in a banner and the kind is off again. */
  private async readWindow(kind: string, r: EventRead, seq: number): Promise<void> {
    const current = () => !this.destroyed && this.windowKinds.get(kind)?.seq === seq;
    if (!current()) return;
    const w = r.window!;
    this.noteQuery(`${r.kinds.join(',')}@${r.offset} [${w.from_ns},${w.to_ns}]`);
    let got: SessionEvent[];
    const abort = this.windowKinds.get(kind)?.abort;
    try {
      got = await this.api.sessionEvents(this.id, r.offset, r.kinds, w, abort?.signal);
    } catch (e) {
      if (!current()) return;
      this.reportMissing('events', e, 'the event list and marks');
      this.windowKinds.delete(kind);
      this.kindsLoading.delete(kind);
      this.eventsChanged();
      return;
    }
    // (Done: its controller lets go of the page's.)
    abort?.abort();
    if (!current()) return;
    const mine = (Array.isArray(got) ? got : []).filter((e) => e.kind === kind);
    this.events = mergeEvents(withoutKind(this.events, kind), mine);
    this.windowKinds.get(kind)!.held = true;
    this.kindsLoading.delete(kind);
    this.banners.clear('events');
    this.eventsChanged();
  }

  /** A kind held within a window switched off: its events dropped. */
  private dropWindow(kind: string): void {
    this.windowKinds.get(kind)?.abort?.abort();
    if (!this.windowKinds.delete(kind)) return;
    this.kindsLoading.delete(kind);
    this.events = withoutKind(this.events, kind);
    this.eventsChanged();
  }

  /** Its entry in the list (mission, parts); without the list they are not shown. */
  private applyList(list: PromiseSettledResult<SessionInfo[]>): void {
    if (list.status !== 'fulfilled' || !Array.isArray(list.value)) return;
    this.info = list.value.find((s) => s.id === this.id);
    this.links = chainLinks(list.value, this.id);
  }

  private applySummary(sum: PromiseSettledResult<SessionStats>): void {
    if (sum.status === 'fulfilled') {
      this.summary = sum.value;
      this.banners.clear('summary');
    } else this.reportMissing('summary', sum.reason, 'the figures');
  }

  /** A new overview (a refresh keeps the detail windows, spliced into it) and the session's
   * length; the cursor stays (one resting at the end follows the end). */
  private applyTrack(track: Track, refresh: boolean): void {
    this.banners.clear('track');
    this.overview = track;
    if (!refresh) this.zoomDetail.track = this.cursorDetail.track = undefined;
    this.merged = mergeTrack(track, ...this.details);
    this.originNs = track.start_ns;
    const n = rowCount(track);
    const lastNs = n ? track.t_ns[n - 1] : this.originNs;
    const endNs = Math.max(track.end_ns ?? 0, track.to_ns ?? 0, lastNs);
    const now = performance.now();
    const oldEnd = this.endS;
    this.endS = Math.max(0, (endNs - this.originNs) / 1e9, this.summary?.duration_s ?? 0);
    const keep = this.clock.at(now);
    this.clock.setEnd(this.endS, now);
    if (keep === 0) this.clock.seek(0, now);
    // Watching a recording: a cursor resting at the end stays at the end.
    if (refresh && !this.clock.playing && oldEnd > 0 && keep >= oldEnd - 1e-6) this.clock.seek(this.endS, now);
    this.el.slider.max = String(this.endS);
    this.el.reload.classList.toggle('hidden', !this.recording);
    this.setStatus(n ? '' : 'This session holds no robot state.');
  }

  /** Draws what was read: the plots, the path (its camera fitted at the first read), the
   * marks, the figures, the event list (its counts too may have grown). */
  private show(refresh: boolean): void {
    if (!this.overview || !this.merged) return;
    this.plots?.setData(this.merged, this.originNs, { min: 0, max: this.endS }, this.events);
    if (!refresh) {
      this.path?.setModel(this.model, DEFAULT_GEOMETRY);
      this.fitPath();
    }
    this.path?.setMarks(this.marks());
    this.renderFigures();
    this.renderEvents();
    this.renderWindow();
    this.dirty = true;
    if (!refresh) void this.loadGeometry(this.overview.robot);
  }

  private async loadGeometry(robot: string): Promise<void> {
    try {
      const info = await this.api.info(robot);
      if (this.destroyed) return;
      this.path?.setModel(this.model, info.geometry);
      this.fitPath();
    } catch {
      /* the robot is gone: the default geometry (Table 1) stays */
    }
  }

  private reportMissing(what: string, e: unknown, needs: string): void {
    // A read the page gave up (it was left) is not missing.
    if (this.destroyed || (e instanceof ApiError && e.cancelled)) return;
    if (noEndpoint(e)) this.banners.set(what, 'warn', `This server has no GET /api/sessions/{id}/${what} yet: ${needs} need a newer msmr-server.`);
    else this.banners.set(what, 'error', `Cannot load the session's ${what}: ${(e as Error).message}`);
  }

  private setStatus(text: string): void {
    this.el.status.textContent = text;
    this.el.status.classList.toggle('hidden', !text);
  }

  private marks(): MarkAnswer[] {
    return this.events
      .filter((e) => e.kind === 'mark' && e.pose && Number.isFinite(e.pose.x))
      .map((e) => ({ robot: this.model.id, stamp_ns: e.stamp_ns ?? e.t_ns, x: e.pose!.x, y: e.pose!.y, theta: e.pose!.theta, note: e.detail ?? '' }));
  }

  private fitPath(): void {
    if (!this.merged || !this.path) return;
    const b = trackBox(this.merged);
    if (b) {
      const mk = this.marks();
      for (const m of mk) {
        b.x0 = Math.min(b.x0, m.x);
        b.x1 = Math.max(b.x1, m.x);
        b.y0 = Math.min(b.y0, m.y);
        b.y1 = Math.max(b.y1, m.y);
      }
      this.path.fitBox(b.x0, b.y0, b.x1, b.y1);
    }
  }

  // --- time -----------------------------------------------------------------------------

  /** The cursor, s since the session's start. */
  get time(): number {
    return this.clock.at(performance.now());
  }

  get cursorNs(): number {
    return this.originNs + this.time * 1e9;
  }

  seek(s: number): void {
    if (!Number.isFinite(s)) return;
    this.clock.seek(s, performance.now());
    this.dirty = true;
    this.frame();
  }

  private frame(): void {
    if (!this.dirty && !this.clock.playing) return;
    this.dirty = false;
    const s = this.clock.at(performance.now());
    const playing = this.clock.playing;
    const playText = playing ? '❚❚ Pause' : '▶ Play';
    if (this.el.play.textContent !== playText) this.el.play.textContent = playText;
    if (document.activeElement !== this.el.slider || playing) this.el.slider.value = String(s);
    this.el.time.textContent = `${formatClock(s)} / ${formatClock(this.endS)}`;
    // Read out as the clock, not as the slider's raw seconds.
    const spoken = `${formatClock(s)} of ${formatClock(this.endS)}`;
    if (this.el.slider.getAttribute('aria-valuetext') !== spoken) this.el.slider.setAttribute('aria-valuetext', spoken);
    const m = this.merged;
    if (!m || rowCount(m) === 0) return;
    const tNs = this.originNs + s * 1e9;
    this.model.show(m, tNs);
    const row = Math.max(0, this.model.row);
    const mode = m.mode?.[row] ?? '—';
    this.el.mode.textContent = String(mode).toUpperCase();
    this.el.mode.className = `pill mode-${mode}`;
    const full = this.overview ? fullResolutionAt(this.overview, this.details, tNs) : false;
    this.el.res.textContent = full ? 'full resolution here' : 'overview here (min/max per bucket)';
    this.plots?.setCursor(s);
    this.eventList.markAt(tNs);
    if (playing) this.prefetch(tNs);
  }

  /** While playing: the stretch about to be played, at full resolution, before it is played. */
  private prefetch(tNs: number): void {
    const ov = this.overview;
    if (!ov || this.cursorDetail.busy || performance.now() < this.prefetchAfter) return;
    const w = playbackWindow(ov, this.details, tNs, this.clock.speed, this.rateHz, this.originNs + this.endS * 1e9);
    if (w) void this.fetchDetail(this.cursorDetail, w.from_ns, w.to_ns, true);
  }

  /** The session's state rate, Hz (50 until the figures say). */
  private get rateHz(): number {
    const s = this.summary;
    return s?.state_rate_hz || (s && s.duration_s > 0 ? s.states / s.duration_s : 50);
  }

  /** One state forward or back. Steps run one after another (a held key queues them), so
   * that each starts where the one before ended, with the full-resolution window it fetched. */
  private step(dir: 1 | -1): Promise<void> {
    this.clock.pause(performance.now());
    this.steps = this.steps
      .then(() => this.stepOnce(dir))
      .catch((e) => this.banners.set('step', 'error', `Cannot step: ${(e as Error).message}`));
    return this.steps;
  }

  private async stepOnce(dir: 1 | -1): Promise<void> {
    const ov = this.overview;
    if (!ov || this.destroyed) return;
    const tNs = this.cursorNs;
    const target = () => (this.merged ? stepIndex(this.merged.t_ns, tNs, dir) : -1);
    // The state stepped to must be a real one too: at the edge of a full-resolution window
    // the next row of the merged view is the overview's, seconds away.
    const i = target();
    const landsInDetail = i < 0 || !this.merged || fullResolutionAt(ov, this.details, this.merged.t_ns[i]);
    if (!fullResolutionAt(ov, this.details, tNs) || !landsInDetail)
      await this.fetchDetail(this.cursorDetail, tNs - STEP_WINDOW_S * 1e9, tNs + STEP_WINDOW_S * 1e9);
    const m = this.merged;
    const j = target();
    if (m && j >= 0) this.seek((m.t_ns[j] - this.originNs) / 1e9);
  }

  private key(e: KeyboardEvent): void {
    const t = e.target as HTMLElement | null;
    if (t && (t.tagName === 'INPUT' || t.tagName === 'SELECT' || t.tagName === 'TEXTAREA')) return;
    if (e.code === 'Space') {
      e.preventDefault();
      this.clock.toggle(performance.now());
      this.dirty = true;
    } else if (e.code === 'ArrowLeft' || e.code === 'ArrowRight') {
      e.preventDefault();
      void this.step(e.code === 'ArrowLeft' ? -1 : 1);
    }
  }

  // --- zoom and full resolution -----------------------------------------------------------

  private zoom(range: { min: number; max: number } | null): void {
    this.plots?.setRange(range ?? undefined);
    this.el.reset.classList.toggle('hidden', !range);
    this.zoomRange = range ?? undefined;
    // The kinds held within a window follow it; the toggles say whether one may be read.
    if (!this.syncWindows()) this.renderEvents();
    if (this.detailTimer) clearTimeout(this.detailTimer);
    this.detailTimer = undefined;
    // Zoomed out, the zoom's window stays loaded: zooming back into it needs no fetch.
    if (range)
      this.detailTimer = setTimeout(() => {
        this.detailTimer = undefined;
        void this.fetchDetail(this.zoomDetail, this.originNs + range.min * 1e9, this.originNs + range.max * 1e9);
      }, DETAIL_DEBOUNCE_MS);
    this.renderWindow();
  }

  /** The detail windows loaded, spliced in this order (the cursor's, always at full
   * resolution, over a zoom's that may be decimated). */
  private get details(): (Track | undefined)[] {
    return [this.zoomDetail.track, this.cursorDetail.track];
  }

  /** The zoomed window, and whether the plots show it at full resolution: only once a window
   * of the zoom's own holds it (the cursor's is replaced at the next step). */
  private renderWindow(): void {
    const r = this.zoomRange;
    if (!r) {
      this.el.win.textContent = '';
      return;
    }
    const ov = this.overview;
    const full = !!ov && !needsDetail(ov, [this.zoomDetail.track], this.originNs + r.min * 1e9, this.originNs + r.max * 1e9);
    const pending = this.detailTimer !== undefined || this.zoomDetail.busy;
    const how = full ? 'full resolution' : pending ? 'fetching…' : 'min/max per bucket';
    this.el.win.textContent = `window ${formatClock(r.min)}–${formatClock(r.max)} · ${how}`;
  }

  /** Fetches [fromNs, toNs] at full resolution (when its states fit one answer) into a slot
   * and splices it into the overview; `ahead` marks a fetch ahead of the playhead. */
  private async fetchDetail(slot: DetailSlot, fromNs: number, toNs: number, ahead = false): Promise<void> {
    const ov = this.overview;
    if (!ov) return;
    const from = Math.max(ov.start_ns, Math.floor(fromNs));
    const to = Math.ceil(toNs);
    // The cursor may use the zoom's window, which stays; the zoom not the cursor's, which goes.
    const loaded = slot === this.zoomDetail ? [slot.track] : this.details;
    if (!(to > from) || !needsDetail(ov, loaded, from, to)) return;
    const seq = ++slot.seq;
    // The slot's fetch under way is given up: its answer would be dropped.
    slot.abort?.abort();
    const abort = (slot.abort = readAbort(this.reads));
    const { maxPoints } = detailMaxPoints(from, to, this.rateHz, this.plots?.plotWidth ?? 800);
    this.lastDetailQuery = { from_ns: from, to_ns: to, max_points: maxPoints };
    slot.busy = true;
    this.el.res.textContent = 'fetching the window…';
    this.renderWindow();
    try {
      const d = await this.api.sessionTrack(this.id, { from_ns: from, to_ns: to, max_points: maxPoints }, abort.signal);
      // Spliced into the overview as it is now (a recording session's is read again).
      if (seq !== slot.seq || this.destroyed || !this.overview) return;
      this.detailFetches++;
      if (ahead) this.aheadFetches++;
      slot.track = d;
      this.merged = mergeTrack(this.overview, ...this.details);
      this.plots?.setData(this.merged, this.originNs, { min: 0, max: this.endS }, this.events);
      this.banners.clear('detail');
    } catch (e) {
      // A fetch given up for a newer one (or the page left) is no failure.
      if (seq === slot.seq && !this.destroyed) {
        if (ahead) this.prefetchAfter = performance.now() + PREFETCH_RETRY_MS;
        this.banners.set('detail', 'error', `Cannot fetch the window at full resolution: ${(e as Error).message}`);
      }
    } finally {
      // (Done: its controller lets go of the page's.)
      abort.abort();
      if (seq === slot.seq) slot.busy = false;
      this.renderWindow();
      this.dirty = true;
    }
  }

  get busy(): boolean {
    return this.zoomDetail.busy || this.cursorDetail.busy;
  }

  // --- figures, events, download -----------------------------------------------------------

  private renderFigures(): void {
    const s = this.summary;
    const o = this.overview;
    const robot = s?.robot ?? o?.robot ?? '';
    const start = s?.start_ns ?? o?.start_ns;
    this.el.title.textContent = `${robot || this.id} · ${start ? new Date(start / 1e6).toLocaleString() : ''}`;
    const items: [string, string][] = [];
    if (s) {
      items.push(
        ['State', s.recording ? 'recording' : s.finished ? 'finished' : 'cut off'],
        ['Duration', formatDuration(s.duration_s)],
        ['Distance', formatMetres(s.front_distance_m)],
        ['Displacement', formatMetres(s.front_displacement_m)],
        ['Rear x-track max / mean', `${formatMetres(s.rear_xtrack_max_m, 3)} / ${formatMetres(s.rear_xtrack_mean_m, 3)}`],
        ['Joint error RMS', `${(s.joint_error_rms_rad * DEG).toFixed(2)}°`],
        ['Joint max', `${(s.joint_max_rad * DEG).toFixed(1)}°`],
        ['States', `${count(s.states)} at ${s.state_rate_hz.toFixed(1)} Hz`],
        ['Commands', Object.entries(s.commands ?? {}).map(([k, v]) => `${k} ${count(v)}`).join(' · ') || '0'],
        ['Events', Object.entries(s.events ?? {}).filter(([, v]) => v > 0).map(([k, v]) => `${k} ${count(v)}`).join(' · ') || 'none'],
        ['Modes', Object.entries(s.mode_s ?? {}).filter(([, v]) => v > 0).map(([k, v]) => `${k} ${formatDuration(v)}`).join(' · ') || '—'],
      );
      s.joints?.forEach((j, i) =>
        items.push([`Joint ${i} error RMS / max`, `${(j.error_rms_rad * DEG).toFixed(2)}° / ${(j.error_max_abs_rad * DEG).toFixed(2)}°`]),
      );
    }
    if (o) items.push(['Overview', o.decimated ? `${rowCount(o)} rows (decimated, min/max per bucket)` : `${rowCount(o)} rows (every state)`]);
    if (robot) this.el.fox.textContent = foxgloveHint(robot);
    this.el.figures.replaceChildren(
      ...items.map(([k, v]) => {
        const d = el('div', 'figure');
        d.append(el('dt', '', k), el('dd', '', v));
        return d;
      }),
    );
  }

  /** The event list: the events read, and how many of each kind the session has (the
   * figures count those not read). */
  private renderEvents(): void {
    const held = kindCounts(this.events);
    const z = this.zoomRange;
    const windowed = new Map<string, WindowHeld>();
    for (const [kind, w] of this.windowKinds) if (w.held) windowed.set(kind, { fromS: w.fromS, toS: w.toS, held: held.get(kind) ?? 0 });
    this.eventList.set(this.events, this.originNs, {
      totals: kindTotals(this.summary?.events, held),
      loaded: this.loaded,
      loading: this.kindsLoading,
      window: z && zoomWindow(z, this.originNs) ? { fromS: z.min, toS: z.max } : undefined,
      windowed,
    });
  }

  /** The mission line: its name and part, links to the previous and the next part. */
  private renderMission(): void {
    const info = this.info;
    const { previous, next } = this.links;
    const items: Node[] = [];
    const sep = () => document.createTextNode(' · ');
    const link = (id: string, text: string, rel: string, testid: string) => {
      const a = el('a', 'part-link', text);
      a.href = `/sessions/${encodeURIComponent(id)}`;
      a.rel = rel;
      a.id = testid;
      a.title = id;
      a.addEventListener('click', (e) => {
        if (e.button !== 0 || e.ctrlKey || e.metaKey || e.shiftKey) return;
        e.preventDefault();
        this.open(id);
      });
      return a;
    };
    items.push(el('span', 'label', 'Mission'));
    items.push(info?.mission ? el('strong', 'mission-name', info.mission) : el('span', 'hint', info ? 'none' : '—'));
    const part = info?.part ?? 1;
    if (part > 1 || previous || next) items.push(sep(), document.createTextNode(`part ${part}`));
    if (previous) items.push(sep(), link(previous.id, '← previous part', 'prev', 'part-previous'));
    if (next) items.push(sep(), link(next.id, 'next part →', 'next', 'part-next'));
    else if (info && info.end_ns === null && info.mission) items.push(sep(), el('span', 'hint', 'recording (a next part follows if the file is split)'));
    this.el.mission.replaceChildren(...items);
  }

  /** The Foxglove layout: fetched with the token (no signed link for it), saved as a file. */
  private async downloadLayout(): Promise<void> {
    try {
      const layout = await this.api.sessionLayout(this.id);
      const blob = new Blob([JSON.stringify(layout, null, 2)], { type: 'application/json' });
      const url = URL.createObjectURL(blob);
      const a = document.createElement('a');
      a.href = url;
      a.download = `${this.id}-foxglove-layout.json`;
      document.body.append(a);
      a.click();
      a.remove();
      // The browser has the file once the click is handled; the URL is freed a moment later.
      setTimeout(() => URL.revokeObjectURL(url), 10_000);
      this.banners.clear('download');
    } catch (e) {
      this.banners.set('download', 'error', `Layout download refused: ${(e as Error).message}`);
    }
  }

  private async download(): Promise<void> {
    try {
      const link = await this.api.sessionLink(this.id);
      // The link carries no token: a signature good for a minute.
      const a = document.createElement('a');
      a.href = link.url;
      a.download = `${this.id}.mcap`;
      document.body.append(a);
      a.click();
      a.remove();
      this.banners.clear('download');
    } catch (e) {
      this.banners.set('download', 'error', `Download refused: ${(e as Error).message}`);
    }
  }

  /** For the browser tests. */
  debug() {
    return {
      time: () => this.time,
      cursorNs: () => this.cursorNs,
      overview: () => this.overview,
      zoomDetail: () => this.zoomDetail.track,
      cursorDetail: () => this.cursorDetail.track,
      merged: () => this.merged,
      events: () => this.events,
      eventQueries: () => this.eventQueries,
      loadedKinds: () => [...this.loaded],
      windowedKinds: () => [...this.windowKinds].map(([kind, w]) => ({ kind, ...w.window, held: w.held })),
      summary: () => this.summary,
      origin: () => this.originNs,
      end: () => this.endS,
      playing: () => this.clock.playing,
      state: () => this.model.state,
      traceLengths: () => this.model.traces.map((r) => r.length),
      plots: () => this.plots,
      path: () => this.path,
      detailFetches: () => this.detailFetches,
      aheadFetches: () => this.aheadFetches,
      info: () => this.info,
      links: () => this.links,
      recording: () => this.recording,
      lastDetailQuery: () => this.lastDetailQuery,
      busy: () => this.busy,
      seek: (s: number) => this.seek(s),
      zoom: (r: { min: number; max: number } | null) => this.zoom(r),
    };
  }
}
