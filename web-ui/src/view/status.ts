// The status bar: the robot's mode in words and colour (from telemetry, never from a button),
// who holds the control lease and whether it is this page, both sockets' link state, the state
// rate, the command round trip p50/p95 and the agent's apply delay, and who this page is.
import type { LinkState } from '../socket';
import type { Mode, LeaseView, WhoAmI } from '../types';
import { setClass, setText } from './dom';

/** No state for this long: the robot's mode is not known any more (the page says so, and
 * stops driving). */
export const STALE_MS = 500;

export const MODE_WORDS: Record<Mode | 'offline' | 'none' | 'stale', string> = {
  idle: 'IDLE',
  teleop: 'TELEOP',
  api: 'API DRIVE',
  watchdog: 'WATCHDOG',
  estop: 'E-STOPPED',
  fault: 'FAULT',
  offline: 'OFFLINE',
  none: 'NO ROBOT',
  stale: 'NO TELEMETRY',
};

/** A line under the mode word saying what it means. */
export const MODE_HINTS: Record<Mode | 'offline' | 'none' | 'stale', string> = {
  idle: 'no command in force',
  teleop: 'driven by a person (teleop)',
  api: 'driven over the HTTP API',
  watchdog: 'stopped: commands stopped coming',
  estop: 'latched: release to continue',
  fault: 'the robot reports a fault',
  offline: 'the robot is not on the network',
  none: 'pick a robot in the fleet list',
  stale: 'no state for over 500 ms',
};

const $ = (id: string) => document.getElementById(id)!;

export function linkText(s: LinkState | undefined, nowMs: number): { text: string; cls: string } {
  if (!s) return { text: 'not used', cls: '' };
  switch (s.kind) {
    case 'open':
      return { text: 'connected', cls: 'ok' };
    case 'connecting':
      return { text: s.attempt ? `reconnecting (try ${s.attempt + 1})` : 'connecting', cls: 'wait' };
    case 'waiting':
      return { text: `lost: retry in ${Math.max(0, Math.ceil((s.retryAt - nowMs) / 1000))} s`, cls: 'bad' };
    case 'stopped':
      return { text: 'closed', cls: '' };
  }
}

export interface StatusModel {
  robot: string | undefined;
  mode: Mode | 'offline' | 'none' | 'stale';
  lease: LeaseView | null | undefined;
  leaseIsMe: boolean;
  telemetry: LinkState | undefined;
  teleop: LinkState | undefined;
  rateHz: number;
  rtt: { n: number; p50: number; p95: number };
  apply: { n: number; p50: number };
  who: WhoAmI | undefined;
  whoMissing: boolean;
  /** Who engaged the e-stop, when the server says. */
  estopBy?: string | null;
}

const ms = (x: number) => (Number.isFinite(x) ? (x < 10 ? x.toFixed(1) : x.toFixed(0)) : '—');

export function renderStatus(m: StatusModel, nowMs: number): void {
  setText($('robot-name'), m.robot ?? '—');
  const mode = $('mode');
  setText($('mode-word'), MODE_WORDS[m.mode]);
  setText($('mode-hint'), m.mode === 'estop' && m.estopBy ? `latched by ${m.estopBy}: release to continue` : MODE_HINTS[m.mode]);
  setClass(mode, `mode mode-${m.mode === 'stale' ? 'offline' : m.mode}`);
  if (mode.dataset.mode !== m.mode) mode.dataset.mode = m.mode;
  const lease = $('lease');
  if (!m.lease) {
    setText(lease, 'free');
    setClass(lease, '');
  } else if (m.leaseIsMe) {
    setText(lease, `THIS PAGE (${m.lease.holder})`);
    setClass(lease, 'you');
  } else {
    setText(lease, `${m.lease.holder} (${m.lease.source})`);
    setClass(lease, 'other');
  }
  for (const [id, s] of [
    ['link-telemetry', m.telemetry],
    ['link-teleop', m.teleop],
  ] as const) {
    const t = linkText(s, nowMs);
    const e = $(id);
    setText(e, t.text);
    setClass(e, `link ${t.cls}`);
  }
  setText($('rate'), m.rateHz > 0 ? `${m.rateHz.toFixed(0)} Hz` : '—');
  setText($('latency'), m.rtt.n ? `${ms(m.rtt.p50)} / ${ms(m.rtt.p95)} ms` : '—');
  setText($('apply'), m.apply.n ? `${ms(m.apply.p50)} ms` : '—');
  setText($('whoami'), m.who ? `${m.who.name} (${m.who.role})` : m.whoMissing ? 'role unknown' : '—');
}
