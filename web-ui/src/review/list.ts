// The session list (`/sessions`): every session in the data directory, newest first, filtered
// by robot, local date and mission (text the name contains), each with the figures of its
// summary (fetched for the sessions shown, a few at a time; the server caches them): robot,
// mission and part, start, duration, distance driven, the rear module's cross-track error,
// e-stops, faults, marks, size, recording or finished. The list is read again every 5 s, and
// the summary of a session still recording with it; the rows are updated in place.
import type { Api } from '../api';
import { ApiError } from '../api';
import type { SessionInfo, SessionStats } from '../types';
import type { Banners } from '../view/banners';
import { datesOf, filterSessions, formatBytes, formatDuration, formatMetres, missionLabel, robotsOf, type SessionFilter } from './sessions';

const LIST_POLL_MS = 5000;
/** A recording session's summary is asked again after this long (so at every list poll). */
const RECORDING_SUMMARY_MS = 4000;
/** Summaries asked at once. */
const PARALLEL = 3;
/** Rows drawn at most (the filters narrow a long list). */
const MAX_ROWS = 300;

function el<K extends keyof HTMLElementTagNameMap>(tag: K, cls?: string, text?: string): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

/** The table's columns, and the cells that hold an element (a link, a pill) or a tooltip. */
const COLUMNS = ['Robot', 'Mission', 'Start', 'Duration', 'Distance', 'Rear x-track max', 'mean', 'E-stops', 'Faults', 'Marks', 'Size', ''];
const MISSION = 1;
const START = 2;
const STATE = 11;

/** Rewriting equal text would still replace the text node; equal text is left alone. */
function setText(node: Element, text: string): void {
  if (node.textContent !== text) node.textContent = text;
}

function setTitle(node: HTMLElement, title: string | undefined): void {
  if (title) node.title = title;
  else node.removeAttribute('title');
}

export class SessionList {
  private list: SessionInfo[] = [];
  private readonly summaries = new Map<string, { s?: SessionStats; at: number; failed?: string }>();
  /** The rows made, by session id: a refresh updates them in place, so that the focus (a link
   * tabbed to) and the scroll stay where the operator left them. */
  private readonly rows = new Map<string, HTMLTableRowElement>();
  private inFlight = new Set<string>();
  private summaryMissing = false;
  private filter: SessionFilter = { robot: '', date: '', mission: '' };
  private timer: ReturnType<typeof setInterval> | undefined;
  readonly root: HTMLElement;
  private readonly robotSel: HTMLSelectElement;
  private readonly dateSel: HTMLSelectElement;
  private readonly missionIn: HTMLInputElement;
  private readonly body: HTMLTableSectionElement;
  private readonly count: HTMLElement;
  loaded = false;

  constructor(
    private readonly api: Api,
    private readonly banners: Banners,
    private readonly open: (id: string) => void,
  ) {
    this.root = el('section', 'sessions');
    this.root.dataset.testid = 'sessions';
    const bar = el('div', 'sessions-bar');
    const rl = el('label', '', 'Robot ');
    this.robotSel = el('select');
    this.robotSel.id = 'filter-robot';
    rl.append(this.robotSel);
    const dl = el('label', '', 'Date ');
    this.dateSel = el('select');
    this.dateSel.id = 'filter-date';
    dl.append(this.dateSel);
    const ml = el('label', '', 'Mission ');
    this.missionIn = el('input');
    this.missionIn.type = 'search';
    this.missionIn.id = 'filter-mission';
    this.missionIn.placeholder = 'name contains…';
    this.missionIn.autocomplete = 'off';
    ml.append(this.missionIn);
    const refresh = el('button', '', 'Refresh');
    refresh.type = 'button';
    refresh.addEventListener('click', () => void this.load());
    this.count = el('span', 'hint');
    bar.append(rl, dl, ml, refresh, this.count);
    const refilter = () => {
      this.filter = { robot: this.robotSel.value, date: this.dateSel.value, mission: this.missionIn.value };
      this.render();
    };
    for (const s of [this.robotSel, this.dateSel]) s.addEventListener('change', refilter);
    this.missionIn.addEventListener('input', refilter);
    const table = el('table', 'session-table');
    const head = el('thead');
    const hr = el('tr');
    for (const h of COLUMNS) hr.append(el('th', '', h));
    head.append(hr);
    this.body = el('tbody');
    this.body.id = 'session-rows';
    table.append(head, this.body);
    this.root.append(bar, table);
  }

  start(): void {
    void this.load();
    this.timer ??= setInterval(() => void this.load(), LIST_POLL_MS);
  }

  stop(): void {
    if (this.timer) clearInterval(this.timer);
    this.timer = undefined;
  }

  private async load(): Promise<void> {
    try {
      this.list = await this.api.sessions();
      this.loaded = true;
      this.banners.clear('sessions');
    } catch (e) {
      this.banners.set('sessions', 'error', `Cannot list sessions: ${(e as Error).message}`);
      return;
    }
    this.fillFilters();
    this.render();
  }

  private fillFilters(): void {
    const fill = (sel: HTMLSelectElement, all: string, values: string[]) => {
      const key = values.join('|');
      if (sel.dataset.key === key) return;
      sel.dataset.key = key;
      const cur = sel.value;
      sel.replaceChildren(new Option(all, ''), ...values.map((v) => new Option(v, v)));
      sel.value = values.includes(cur) ? cur : '';
    };
    fill(this.robotSel, 'All robots', robotsOf(this.list));
    fill(this.dateSel, 'All dates', datesOf(this.list));
    this.filter = { robot: this.robotSel.value, date: this.dateSel.value, mission: this.missionIn.value };
  }

  private render(): void {
    const shown = filterSessions(this.list, this.filter).slice(0, MAX_ROWS);
    this.count.textContent = `${shown.length} of ${this.list.length} session${this.list.length === 1 ? '' : 's'}`;
    const listed = new Set(this.list.map((s) => s.id));
    for (const id of this.rows.keys()) if (!listed.has(id)) this.rows.delete(id);
    if (!shown.length) {
      const tr = el('tr');
      const td = el('td', 'hint', this.list.length ? 'No session matches the filter.' : 'No session recorded yet.');
      td.colSpan = COLUMNS.length;
      tr.append(td);
      this.body.replaceChildren(tr);
    } else this.placeRows(shown.map((s) => this.rowOf(s)));
    this.fetchSummaries(shown);
  }

  /** The session's row, made once and filled with its figures as they are now. */
  private rowOf(s: SessionInfo): HTMLTableRowElement {
    let tr = this.rows.get(s.id);
    if (!tr) {
      tr = this.newRow(s);
      this.rows.set(s.id, tr);
    }
    this.fillRow(tr, s);
    return tr;
  }

  /** Puts these rows in the table in this order and takes the others out, moving only the
   * rows out of place: a row taken out of the document, even to go back, loses the focus. */
  private placeRows(rows: HTMLTableRowElement[]): void {
    const wanted = new Set<Element>(rows);
    for (const child of [...this.body.children]) if (!wanted.has(child)) child.remove();
    rows.forEach((tr, i) => {
      const at = this.body.children[i];
      if (at !== tr) this.body.insertBefore(tr, at ?? null);
    });
  }

  /** A session's row: empty cells, its link, and what a click on it does. */
  private newRow(s: SessionInfo): HTMLTableRowElement {
    const tr = el('tr', 'session-row');
    tr.dataset.session = s.id;
    for (let i = 0; i < COLUMNS.length; i++) tr.append(el('td'));
    const a = el('a');
    a.href = `/sessions/${encodeURIComponent(s.id)}`;
    a.addEventListener('click', (e) => {
      if (e.button !== 0 || e.ctrlKey || e.metaKey || e.shiftKey) return;
      e.preventDefault();
      this.open(s.id);
    });
    tr.cells[START].append(a);
    tr.cells[STATE].append(el('span'));
    tr.addEventListener('click', (e) => {
      if ((e.target as HTMLElement).closest('a')) return;
      this.open(s.id);
    });
    return tr;
  }

  /** Writes the session's figures into its row, touching only what changed. */
  private fillRow(tr: HTMLTableRowElement, s: SessionInfo): void {
    const sum = this.summaries.get(s.id)?.s;
    const failed = this.summaries.get(s.id)?.failed;
    // Not "…" forever: a summary the server could not give says so (the reason in the tooltip).
    const pending = failed && !sum ? 'failed' : this.summaryMissing ? '—' : '…';
    const recording = sum ? sum.recording : s.end_ns === null;
    const dur = sum?.duration_s ?? (s.end_ns !== null ? (s.end_ns - s.start_ns) / 1e9 : (Date.now() * 1e6 - s.start_ns) / 1e9);
    const count = (n: number | undefined) => (sum ? String(n ?? 0) : pending);
    const texts = [
      s.robot,
      missionLabel(s),
      new Date(s.start_ns / 1e6).toLocaleString(),
      formatDuration(dur),
      sum ? formatMetres(sum.front_distance_m) : pending,
      sum ? formatMetres(sum.rear_xtrack_max_m, 3) : pending,
      sum ? formatMetres(sum.rear_xtrack_mean_m, 3) : pending,
      count(sum?.estops),
      count(sum?.faults),
      count(sum?.marks),
      formatBytes(s.bytes),
      stateLabel(s, recording),
    ];
    // The start and the state are written into the link and the pill the cells hold.
    texts.forEach((text, i) => setText(i === START || i === STATE ? tr.cells[i].firstElementChild! : tr.cells[i], text));
    const mission = tr.cells[MISSION];
    mission.className = s.mission ? 'mission-cell' : 'mission-cell none';
    setTitle(mission, s.previous ? `continues ${s.previous}` : undefined);
    tr.cells[STATE].firstElementChild!.className = `pill ${stateLabel(s, recording)}`;
    setTitle(tr, failed);
    tr.classList.toggle('summary-failed', !!failed);
    tr.classList.toggle('had-estop', !!sum && sum.estops > 0);
  }

  private fetchSummaries(shown: SessionInfo[]): void {
    if (this.summaryMissing) return;
    const now = Date.now();
    const want = shown.filter((s) => {
      const c = this.summaries.get(s.id);
      if (this.inFlight.has(s.id)) return false;
      if (!c) return true;
      if (c.failed) return now - c.at > 30_000;
      return (c.s?.recording || s.end_ns === null) && now - c.at > RECORDING_SUMMARY_MS;
    });
    const next = () => {
      if (this.inFlight.size >= PARALLEL || this.summaryMissing) return;
      const s = want.shift();
      if (!s) return;
      this.inFlight.add(s.id);
      this.api
        .sessionSummary(s.id)
        .then((sum) => this.summaries.set(s.id, { s: sum, at: Date.now() }))
        .catch((e: unknown) => {
          if (e instanceof ApiError && e.missing && /no endpoint/i.test(e.message)) {
            this.summaryMissing = true;
            this.banners.set(
              'summary',
              'warn',
              'This server has no GET /api/sessions/{id}/summary yet: the list shows what /api/sessions knows (robot, start, size); a newer msmr-server adds the figures.',
            );
          } else this.summaries.set(s.id, { at: Date.now(), failed: `summary: ${(e as Error).message}` });
        })
        .finally(() => {
          this.inFlight.delete(s.id);
          this.updateRow(s);
          next();
        });
      next();
    };
    next();
  }

  private updateRow(s: SessionInfo): void {
    const tr = this.rows.get(s.id);
    if (tr) this.fillRow(tr, s);
  }
}

/** The state a row's pill shows (and its class): a file cut off by a crash is "recovering"
 * while the server rewrites it. */
export function stateLabel(s: SessionInfo, recording: boolean): 'recording' | 'recovering' | 'finished' {
  if (recording) return 'recording';
  return s.recovering ? 'recovering' : 'finished';
}
