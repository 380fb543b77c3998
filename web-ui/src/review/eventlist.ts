// The session page's event list: a toggle per kind with its count (what is listed, and drawn
// in full on the plots), a line on what is not listed, and the events of the kinds shown, a
// click on one seeking to it. The list is windowed (events.ts): however many events there are,
// the DOM holds the rows in view and a few either side, of one fixed height, the rest being
// the list's padding, in a box of its own that scrolls (a flex item cannot shrink below its
// padding: the list itself would grow as tall as all its rows). A kind flooding the session (a fault flapping every tick, its
// mode changes) is hidden at first; marks and e-stops are always listed at first. A kind may be
// counted (by the summary) but not read yet: its toggle says how many there are, and switching
// it on asks the session to read it ("loading…" until then; off again if the read failed).
// A kind too many to read whole takes no click, but while the plots are zoomed into a window
// short enough (eventload.ts WINDOW_READ_S) its toggle reads the kind's events of that window
// ("· N in view"); switched off, they are dropped.
import type { SessionEvent } from '../types';
import { indexAtOrBefore } from './columns';
import { kindTotals } from './eventload';
import {
  hiddenLine,
  kindCounts,
  readable,
  rowWindow,
  shownAtFirst,
  shownIndices,
  windowCount,
  windowLabel,
  WINDOW_READ_S,
  type SWindow,
  type WindowHeld,
} from './events';
import { formatClock } from './sessions';

/** The kinds of a session as the session knows them: how many of each there are, which are
 * read (undefined: every kind) and which are being read; the zoomed window when it is short
 * enough to read a kind too many to read whole within, and those held only within a window. */
export interface KindsKnown {
  totals: ReadonlyMap<string, number>;
  loaded?: ReadonlySet<string>;
  loading?: ReadonlySet<string>;
  window?: SWindow;
  windowed?: ReadonlyMap<string, WindowHeld>;
}

/** A row's height, px (with the gap under it): rows not in the DOM are this much padding. */
export const EVENT_ROW_PX = 34;

function el<K extends keyof HTMLElementTagNameMap>(tag: K, cls?: string, text?: string): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

export class EventList {
  readonly root: HTMLElement;
  private readonly head: HTMLElement;
  private readonly kinds: HTMLElement;
  private readonly note: HTMLElement;
  private readonly scroller: HTMLElement;
  private readonly list: HTMLUListElement;
  private readonly resizer: ResizeObserver;
  private events: readonly SessionEvent[] = [];
  private originNs = 0;
  /** Events of each kind the session has (read or not), in the order of the toggles. */
  private counts = new Map<string, number>();
  /** The kinds read (undefined: all of them), and those being read. */
  private loaded: ReadonlySet<string> | undefined;
  private loading: ReadonlySet<string> = new Set();
  /** The zoomed window a too-many kind may be read within (undefined: none), and the kinds
   * held only within a window. */
  private window: SWindow | undefined;
  private windowed: ReadonlyMap<string, WindowHeld> = new Map();
  /** The kinds switched on before they were read: listed from the top once read, switched
   * off again if their read fails. */
  private readonly requested = new Set<string>();
  /** The kinds the operator turned on or off (kept when a recording session adds events). */
  private readonly choices = new Map<string, boolean>();
  private shown = new Set<string>();
  /** The positions in `events` of those listed, and their times (ns), in order. */
  private listed: Int32Array = new Int32Array(0);
  private listedTimes = new Float64Array(0);
  /** The rows in the DOM, by their place in the list, and the event each shows. */
  private rows = new Map<number, HTMLLIElement>();
  private readonly rowEvents = new WeakMap<HTMLLIElement, SessionEvent>();
  /** The kinds' toggles, kept across refreshes (a toggle rebuilt loses the focus). */
  private readonly toggles = new Map<string, HTMLButtonElement>();
  /** The place in the list of the event highlighted (-1: none), and the cursor it is for, ns. */
  private current = -1;
  private cursorNs = -Infinity;

  constructor(
    private readonly seek: (s: number) => void,
    /** The kinds listed changed (the plots draw those in full, the others as ticks). */
    private readonly onKinds: (shown: ReadonlySet<string>) => void,
    /** A kind not read yet was switched on: read it (the session then calls `set` again). */
    private readonly load: (kind: string) => void = () => {},
    /** A kind held only within a window was switched off: drop its events. */
    private readonly drop: (kind: string) => void = () => {},
  ) {
    this.root = el('aside', 'events-panel');
    this.head = el('h2', '', 'Events');
    this.kinds = el('div', 'event-kinds');
    this.kinds.id = 'event-kinds';
    this.note = el('p', 'hint events-hidden hidden');
    this.note.id = 'events-hidden';
    this.note.setAttribute('aria-live', 'polite');
    this.scroller = el('div', 'event-scroll');
    this.scroller.id = 'events-scroll';
    this.list = el('ul', 'event-list');
    this.list.id = 'events';
    this.scroller.append(this.list);
    this.scroller.addEventListener('scroll', () => this.drawRows());
    this.resizer = new ResizeObserver(() => this.drawRows());
    this.resizer.observe(this.scroller);
    this.root.append(this.head, this.kinds, this.note, this.scroller);
  }

  destroy(): void {
    this.resizer.disconnect();
  }

  /** The kinds listed. */
  get shownKinds(): ReadonlySet<string> {
    return this.shown;
  }

  /** Lists these events (sorted by time), times shown from `originNs`, of the kinds `known`
   * (default: those of the events, all read). */
  set(events: readonly SessionEvent[], originNs: number, known?: KindsKnown): void {
    this.events = events;
    this.originNs = originNs;
    // The toggles keep their order: kinds new to the list go after them.
    this.counts = kindTotals(undefined, known?.totals ?? kindCounts(events), [...this.counts.keys()]);
    this.loaded = known?.loaded;
    this.loading = known?.loading ?? new Set();
    this.window = known?.window;
    this.windowed = known?.windowed ?? new Map();
    // A kind switched on and now read is listed from the top; one whose read failed is off.
    let fromTop = false;
    for (const kind of this.requested) {
      if (this.isLoaded(kind)) fromTop = true;
      else if (this.loading.has(kind)) continue;
      else this.choices.delete(kind);
      this.requested.delete(kind);
    }
    this.relist(fromTop);
  }

  /** Whether a kind's events are held, all of them or those of a window. */
  private isLoaded(kind: string): boolean {
    return !this.loaded || this.loaded.has(kind) || this.windowed.has(kind);
  }

  /** The window a kind is held within, if it is held only within one. */
  private windowOf(kind: string): WindowHeld | undefined {
    return this.loaded && !this.loaded.has(kind) ? this.windowed.get(kind) : undefined;
  }

  /** Highlights the newest event listed at or before tNs (a binary search: every frame). */
  markAt(tNs: number): void {
    this.cursorNs = tNs;
    const i = this.newestListedAt(tNs);
    if (i === this.current) return;
    this.rows.get(this.current)?.classList.remove('current');
    this.rows.get(i)?.classList.add('current');
    this.current = i;
  }

  private newestListedAt(tNs: number): number {
    return indexAtOrBefore(this.listedTimes, tNs + 1);
  }

  /** The kinds shown and the events listed (from the top when the kinds changed; events
   * added to a recording session keep the scroll). */
  private relist(fromTop: boolean): void {
    this.shown = new Set(
      [...this.counts].filter(([k, n]) => this.isLoaded(k) && (this.choices.get(k) ?? shownAtFirst(k, n))).map(([k]) => k),
    );
    this.listed = shownIndices(this.events, this.shown);
    this.listedTimes = Float64Array.from(this.listed, (i) => this.events[i].t_ns);
    const total = [...this.counts.values()].reduce((a, n) => a + n, 0);
    this.head.textContent = `Events (${total.toLocaleString('en-US')})`;
    this.drawKinds();
    const note = hiddenLine(this.counts, this.shown, this.loaded, { window: this.window, windowed: this.windowed, loading: this.loading });
    // Set only when it changes: the line is a live region (what is being fetched, what is
    // not loaded), and a refresh must not have it read out again.
    if (this.note.textContent !== note) this.note.textContent = note;
    this.note.classList.toggle('hidden', !note);
    // Rows still showing the event at their place are kept (a row rebuilt loses the focus):
    // events read later may come before them, so a row's place is checked by its event.
    const kept = fromTop ? [] : [...this.rows].filter(([k, li]) => k < this.listed.length && this.rowEvents.get(li) === this.events[this.listed[k]]);
    for (const [k, li] of kept) li.dataset.index = String(this.listed[k]);
    this.rows = new Map(kept);
    this.current = this.newestListedAt(this.cursorNs);
    for (const [k, li] of this.rows) li.classList.toggle('current', k === this.current);
    if (fromTop) this.scroller.scrollTop = 0;
    this.drawRows();
    this.onKinds(this.shown);
  }

  /** A toggle per kind with its count, each updated in place: on, off, not read yet (off),
   * or being read (it says so and takes no click; still focusable, as a disabled button is not).
   * A kind too many to read whole takes no click either, unless the zoomed window is short
   * enough to read it within (`in-window`); held only within a window (`windowed`), it says
   * how many of its events are in view. */
  private drawKinds(): void {
    const toggles = [...this.counts].map(([kind, n]) => {
      const b = this.toggles.get(kind) ?? this.toggle(kind);
      const on = this.shown.has(kind);
      const loading = this.loading.has(kind);
      const unread = !this.isLoaded(kind);
      const held = this.windowOf(kind);
      const big = unread && !readable(n);
      const inWindow = big && !!this.window;
      const tooMany = big && !this.window;
      const count = n.toLocaleString('en-US');
      b.className =
        `toggle kind-toggle${on ? ' on' : ''}${unread ? ' not-loaded' : ''}${loading ? ' loading' : ''}` +
        `${tooMany ? ' too-many' : ''}${inWindow ? ' in-window' : ''}${held ? ' windowed' : ''}`;
      b.setAttribute('aria-pressed', String(on));
      b.setAttribute('aria-disabled', String(loading || tooMany));
      b.setAttribute('aria-busy', String(loading));
      b.title = loading
        ? inWindow
          ? `fetching the ${kind} events of ${windowLabel(this.window!)}…`
          : `fetching the ${count} ${kind} events…`
        : tooMany
          ? `${count} ${kind} events: too many to load in the browser; open the downloaded .mcap in Foxglove, or zoom the plots into ${WINDOW_READ_S / 60} min or less to list those of that window`
          : inWindow
            ? `fetch and list the ${kind} events of the window shown, ${windowLabel(this.window!)} (${count} in all: too many to load whole)`
            : held
              ? `hide the ${kind} events of ${windowLabel(held)} (${held.held.toLocaleString('en-US')} of ${count}: only the window shown is loaded)`
              : unread
                ? `fetch and list the ${count} ${kind} events (not loaded yet)`
                : `${on ? 'hide' : 'list'} the ${kind} events (${on ? 'ticks' : 'lines, or ticks where too dense for lines,'} on the plots)`;
      b.lastChild!.textContent = ` ${held ? windowCount(n, held.held) : count}${loading ? ' · loading…' : ''}`;
      return b;
    });
    placeChildren(this.kinds, toggles);
    this.kinds.classList.toggle('hidden', !toggles.length);
  }

  private toggle(kind: string): HTMLButtonElement {
    const b = el('button');
    b.type = 'button';
    b.dataset.kind = kind;
    b.append(el('span', `pill ev-${kind}`, kind), document.createTextNode(''));
    b.addEventListener('click', () => {
      if (this.loading.has(kind)) return;
      if (this.windowOf(kind)) {
        // Held only within a window: off drops them (another window reads them again).
        this.choices.delete(kind);
        this.drop(kind);
        return;
      }
      if (!this.isLoaded(kind)) {
        if (!readable(this.counts.get(kind) ?? 0) && !this.window) return;
        // Listed once read (the session calls `set` again, first to say it is being read).
        this.choices.set(kind, true);
        this.requested.add(kind);
        this.load(kind);
        return;
      }
      this.choices.set(kind, !this.shown.has(kind));
      this.relist(true);
    });
    this.toggles.set(kind, b);
    return b;
  }

  /** The rows in view and a few either side; the others are the list's padding. */
  private drawRows(): void {
    const count = this.listed.length;
    if (!count) {
      this.list.style.padding = '0';
      this.list.replaceChildren(el('li', 'hint', this.counts.size ? 'No event of the kinds shown.' : 'No events.'));
      return;
    }
    const { from, to } = rowWindow(count, this.scroller.scrollTop, this.scroller.clientHeight, EVENT_ROW_PX);
    const rows = new Map<number, HTMLLIElement>();
    for (let k = from; k < to; k++) rows.set(k, this.rows.get(k) ?? this.row(k));
    this.rows = rows;
    this.list.style.paddingTop = `${from * EVENT_ROW_PX}px`;
    this.list.style.paddingBottom = `${(count - to) * EVENT_ROW_PX}px`;
    placeChildren(this.list, [...rows.values()]);
  }

  /** The row of the k-th event listed. */
  private row(k: number): HTMLLIElement {
    const i = this.listed[k];
    const e = this.events[i];
    const li = el('li', `event kind-${e.kind}${k === this.current ? ' current' : ''}`);
    li.dataset.index = String(i);
    li.dataset.kind = e.kind;
    this.rowEvents.set(li, e);
    li.style.height = `${EVENT_ROW_PX}px`;
    const b = el('button', 'event-button');
    b.type = 'button';
    const s = (e.t_ns - this.originNs) / 1e9;
    b.append(el('span', 'event-time', formatClock(s)), el('span', `pill ev-${e.kind}`, e.kind), el('span', 'event-detail', e.detail ?? ''));
    if (e.pose) b.title = `at x ${e.pose.x.toFixed(3)} m, y ${e.pose.y.toFixed(3)} m`;
    b.addEventListener('click', () => this.seek(s));
    li.append(b);
    return li;
  }
}

/** Puts these children in `parent` in this order and takes the others out, moving only those
 * out of place: a row taken out of the document, even to go back, loses the focus. */
function placeChildren(parent: HTMLElement, children: HTMLElement[]): void {
  const wanted = new Set<Element>(children);
  for (const c of [...parent.children]) if (!wanted.has(c)) c.remove();
  children.forEach((c, i) => {
    const at = parent.children[i];
    if (at !== c) parent.insertBefore(c, at ?? null);
  });
}
