// The session list (`/sessions`): every session in the data directory, newest first, filtered
// by robot, local date and mission (text the name contains), each with the figures of its
// summary (fetched for the sessions shown, a few at a time; the server caches them): robot,
// mission and part, start, duration, distance driven, the rear module's cross-track error,
// e-stops, faults, marks, size, recording or finished. The list is read again every 5 s, and
// the summary of a session still recording with it.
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

export class SessionList {
  private list: SessionInfo[] = [];
  private readonly summaries = new Map<string, { s?: SessionStats; at: number; failed?: string }>();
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
    for (const h of ['Robot', 'Mission', 'Start', 'Duration', 'Distance', 'Rear x-track max', 'mean', 'E-stops', 'Faults', 'Marks', 'Size', ''])
      hr.append(el('th', '', h));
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
    if (!shown.length) {
      const tr = el('tr');
      const td = el('td', 'hint', this.list.length ? 'No session matches the filter.' : 'No session recorded yet.');
      td.colSpan = 12;
      tr.append(td);
      this.body.replaceChildren(tr);
    } else this.body.replaceChildren(...shown.map((s) => this.row(s)));
    this.fetchSummaries(shown);
  }

  private row(s: SessionInfo): HTMLTableRowElement {
    const sum = this.summaries.get(s.id)?.s;
    const failed = this.summaries.get(s.id)?.failed;
    // Not "…" forever: a summary the server could not give says so (the reason in the tooltip).
    const pending = failed && !sum ? 'failed' : '…';
    const tr = el('tr', 'session-row');
    tr.dataset.session = s.id;
    const recording = sum ? sum.recording : s.end_ns === null;
    const a = el('a', '', new Date(s.start_ns / 1e6).toLocaleString());
    a.href = `/sessions/${encodeURIComponent(s.id)}`;
    a.addEventListener('click', (e) => {
      if (e.button !== 0 || e.ctrlKey || e.metaKey || e.shiftKey) return;
      e.preventDefault();
      this.open(s.id);
    });
    const startTd = el('td');
    startTd.append(a);
    const dur = sum?.duration_s ?? (s.end_ns !== null ? (s.end_ns - s.start_ns) / 1e9 : (Date.now() * 1e6 - s.start_ns) / 1e9);
    const count = (n: number | undefined) => (sum ? String(n ?? 0) : pending);
    const mission = el('td', s.mission ? 'mission-cell' : 'mission-cell none', missionLabel(s));
    if (s.previous) mission.title = `continues ${s.previous}`;
    const cells: (string | HTMLElement)[] = [
      s.robot,
      mission,
      startTd,
      formatDuration(dur),
      sum ? formatMetres(sum.front_distance_m) : pending,
      sum ? formatMetres(sum.rear_xtrack_max_m, 3) : pending,
      sum ? formatMetres(sum.rear_xtrack_mean_m, 3) : pending,
      count(sum?.estops),
      count(sum?.faults),
      count(sum?.marks),
      formatBytes(s.bytes),
    ];
    for (const c of cells) {
      if (typeof c === 'string') tr.append(el('td', '', this.summaryMissing && c === '…' ? '—' : c));
      else tr.append(c);
    }
    const state = el('td');
    state.append(el('span', recording ? 'pill recording' : 'pill finished', recording ? 'recording' : 'finished'));
    tr.append(state);
    if (failed) {
      tr.title = failed;
      tr.classList.add('summary-failed');
    }
    if (sum && sum.estops > 0) tr.classList.add('had-estop');
    tr.addEventListener('click', (e) => {
      if ((e.target as HTMLElement).closest('a')) return;
      this.open(s.id);
    });
    return tr;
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
    const old = this.body.querySelector<HTMLTableRowElement>(`tr[data-session="${CSS.escape(s.id)}"]`);
    if (old) old.replaceWith(this.row(s));
  }
}
