import { describe, expect, it } from 'vitest';
import { missionControl, missionNameProblem, missionOf, type MissionState } from '../src/mission';
import { RecorderAlert, recorderWarning } from '../src/recorder';
import type { RecorderStatus, SessionInfo } from '../src/types';

const s = (id: string, robot: string, start: number, end: number | null, mission: string | null = null, part = 1, previous: string | null = null): SessionInfo => ({
  id,
  robot,
  start_ns: start,
  end_ns: end,
  bytes: 1,
  messages: 1,
  mission,
  part,
  previous,
});

describe('the mission of a robot, from the session list', () => {
  const list = [
    s('a', 'sim-1', 10, 20),
    s('b', 'sim-1', 20, 30, 'Hull port side'),
    s('c', 'sim-1', 30, null, 'Hull port side', 2, 'b'),
    s('d', 'sim-2', 15, null),
  ];
  it('is the mission of its session still recording', () => {
    expect(missionOf(list, 'sim-1')).toEqual({ recording: true, session: 'c', mission: 'Hull port side', part: 2 });
    expect(missionOf(list, 'sim-2')).toEqual({ recording: true, session: 'd', mission: null, part: 1 });
  });
  it('is none for a robot not being recorded, whatever its finished files were', () => {
    expect(missionOf([s('b', 'sim-1', 20, 30, 'Hull')], 'sim-1')).toEqual({ recording: false, session: undefined, mission: null, part: 1 });
    expect(missionOf(list, 'sim-3').recording).toBe(false);
  });
  it('takes the newest open file should two be open, and reads servers without missions', () => {
    const old = { id: 'x', robot: 'sim-1', start_ns: 5, end_ns: null, bytes: 0, messages: 0 };
    expect(missionOf([...list, old], 'sim-1').session).toBe('c');
    expect(missionOf([old], 'sim-1')).toEqual({ recording: true, session: 'x', mission: null, part: 1 });
  });
});

describe('mission names', () => {
  it('are refused as the server refuses them', () => {
    expect(missionNameProblem('Hull port side')).toBeNull();
    expect(missionNameProblem('  padded  ')).toBeNull();
    expect(missionNameProblem('')).toMatch(/needs a name/);
    expect(missionNameProblem('   ')).toMatch(/needs a name/);
    expect(missionNameProblem('x'.repeat(80))).toBeNull();
    expect(missionNameProblem('x'.repeat(81))).toMatch(/80/);
    // Characters, not UTF-16 units: 80 emoji are 160 units and still fit.
    expect(missionNameProblem('🚢'.repeat(80))).toBeNull();
    expect(missionNameProblem('two\nlines')).toMatch(/one line/);
    expect(missionNameProblem('tab\there')).toMatch(/one line/);
  });
});

describe('the Mission control', () => {
  const running: MissionState = { recording: true, session: 'c', mission: 'Hull port side', part: 1 };
  const none: MissionState = { recording: true, session: 'd', mission: null, part: 1 };
  const base = { canOperate: true, robot: 'sim-1', state: none, name: 'Tank 3', busy: false };
  it('says what runs', () => {
    expect(missionControl({ ...base, state: running }).now).toBe('“Hull port side”');
    expect(missionControl({ ...base, state: { ...running, part: 3 } }).now).toBe('“Hull port side” (part 3)');
    expect(missionControl(base).now).toBe('no mission');
    expect(missionControl({ ...base, state: { recording: false, session: undefined, mission: null, part: 1 } }).now).toMatch(/not recording/);
    expect(missionControl({ ...base, state: undefined }).now).toBe('…');
    expect(missionControl({ ...base, robot: undefined }).now).toBe('no robot picked');
    expect(missionControl({ ...base, state: running }).running).toBe(true);
  });
  it('starts with a name, for an operator, one call at a time; starting while one runs is allowed', () => {
    expect(missionControl(base).startDisabled).toBe(false);
    expect(missionControl({ ...base, state: running }).startDisabled).toBe(false);
    expect(missionControl({ ...base, name: '  ' })).toMatchObject({ startDisabled: true, startWhy: 'a mission needs a name' });
    expect(missionControl({ ...base, canOperate: false })).toMatchObject({ startDisabled: true, endDisabled: true, startWhy: 'missions need an operator token' });
    expect(missionControl({ ...base, busy: true })).toMatchObject({ startDisabled: true, endDisabled: true });
    expect(missionControl({ ...base, robot: undefined }).startDisabled).toBe(true);
  });
  it('ends a mission that runs; not when the list shows none, but when it cannot tell', () => {
    expect(missionControl({ ...base, state: running, name: '' }).endDisabled).toBe(false);
    expect(missionControl(base)).toMatchObject({ endDisabled: true, endWhy: 'no mission runs' });
    // Not recording (offline, or a failing data directory): a mission may be kept.
    expect(missionControl({ ...base, state: { recording: false, session: undefined, mission: null, part: 1 } }).endDisabled).toBe(false);
  });
  it('shows a mission the server kept without a file while the robot is not recorded', () => {
    const off: MissionState = { recording: false, session: undefined, mission: null, part: 1 };
    expect(missionControl({ ...base, state: off, kept: 'Tank 3' })).toMatchObject({ now: expect.stringMatching(/^“Tank 3” \(kept/), running: true, endDisabled: false });
    // Recorded again, the list rules.
    expect(missionControl({ ...base, state: none, kept: 'Tank 3' }).now).toBe('no mission');
    expect(missionControl({ ...base, state: running, kept: 'Tank 3' }).now).toBe('“Hull port side”');
  });
});

describe('the recorder banner', () => {
  const ok: RecorderStatus = { status: 'ok', line: 'recording: 1 session files open', failures: [], recording: 1, dropped: 0, bad_payloads: 0, write_errors: 0 };
  const failing = (file: string): RecorderStatus => ({
    ...ok,
    status: 'failing',
    line: `recording FAILING for 1 robot(s) (sim-1: cannot create ${file}: No such file or directory (os error 2)); driving is not affected. Free space in the data directory or fix its permissions`,
    failures: [{ robot: 'sim-1', since_ns: 1, error: `cannot create ${file}` }],
    recording: 0,
    write_errors: 1,
  });
  it('shows the server line while failing, nothing when well or unknown', () => {
    expect(recorderWarning(ok)).toBeNull();
    expect(recorderWarning(undefined)).toBeNull();
    expect(recorderWarning(failing('/d/a.mcap'))).toMatch(/^recording FAILING .* driving is not affected/);
    expect(recorderWarning({ ...failing('/d/a.mcap'), line: '' })).toMatch(/FAILING for sim-1 \(cannot create \/d\/a.mcap\); driving is not affected/);
  });
  it('is shown once, updated when the line changes, hidden when well again', () => {
    const a = new RecorderAlert();
    expect(a.update(ok)).toBeUndefined();
    expect(a.update(failing('/d/a.mcap'))).toMatch(/a\.mcap/);
    expect(a.showing).toBe(true);
    expect(a.update(failing('/d/a.mcap'))).toBeUndefined();
    expect(a.update(failing('/d/b.mcap'))).toMatch(/b\.mcap/);
    expect(a.update(ok)).toBeNull();
    expect(a.showing).toBe(false);
    expect(a.update(ok)).toBeUndefined();
    // A reading without the recorder (an older server) hides nothing that is not there.
    expect(a.update(undefined)).toBeUndefined();
  });
  it('dismissed, stays away until the recorder has been well again', () => {
    const a = new RecorderAlert();
    expect(a.update(failing('/d/a.mcap'))).toBeTruthy();
    a.dismiss();
    expect(a.update(failing('/d/b.mcap'))).toBeUndefined();
    expect(a.update(ok)).toBeUndefined();
    expect(a.update(failing('/d/c.mcap'))).toMatch(/c\.mcap/);
  });
});
