// Missions, pure: a robot's current mission read from the session list (the mission of its
// session still recording), a mission name checked as the server checks it, and what the
// live page's Mission control says and allows. No DOM.
import type { SessionInfo } from './types';

/** The server's longest mission name, characters (code points, once trimmed). */
export const MISSION_NAME_MAX = 80;

/** What the session list says of one robot's recording now. */
export interface MissionState {
  /** Whether one of its files is being written (`end_ns === null`). */
  recording: boolean;
  /** The session being written, if any. */
  session: string | undefined;
  /** Its mission's name, null outside a mission (and when not recording). */
  mission: string | null;
  /** The part of its chain the file is (1 when unknown). */
  part: number;
}

/** The robot's recording now: its newest session with `end_ns === null`. */
export function missionOf(list: readonly SessionInfo[], robot: string): MissionState {
  let open: SessionInfo | undefined;
  for (const s of list)
    if (s.robot === robot && s.end_ns === null && (!open || s.start_ns > open.start_ns || (s.start_ns === open.start_ns && s.id > open.id))) open = s;
  if (!open) return { recording: false, session: undefined, mission: null, part: 1 };
  return { recording: true, session: open.id, mission: open.mission ?? null, part: open.part ?? 1 };
}

/** Why a mission name would be refused, in words; null when the server takes it. */
export function missionNameProblem(name: string): string | null {
  const t = name.trim();
  if (!t) return 'a mission needs a name';
  if ([...t].length > MISSION_NAME_MAX) return `at most ${MISSION_NAME_MAX} characters`;
  if (/\p{Cc}/u.test(t)) return 'one line of text (no control characters)';
  return null;
}

/** The control's inputs: the role, the robot picked, its state, the name typed, a call out. */
export interface MissionControlModel {
  canOperate: boolean;
  robot: string | undefined;
  /** undefined until the session list has been read. */
  state: MissionState | undefined;
  name: string;
  busy: boolean;
  /** A mission this page started that the server kept without a file to record it in (its
   * answer was 503: the data directory takes no files); shown while the robot is not being
   * recorded. */
  kept?: string;
}

export interface MissionControlView {
  /** The line saying what runs: `“Hull port side”`, `no mission`, … */
  now: string;
  /** Whether a mission is known to run (for the look). */
  running: boolean;
  startDisabled: boolean;
  endDisabled: boolean;
  /** Why Start is disabled ('' when it is not), for its title. */
  startWhy: string;
  endWhy: string;
}

export function missionControl(m: MissionControlModel): MissionControlView {
  const s = m.state;
  let now: string;
  if (!m.robot) now = 'no robot picked';
  else if (!s) now = '…';
  else if (s.mission !== null) now = `“${s.mission}”${s.part > 1 ? ` (part ${s.part})` : ''}`;
  else if (s.recording) now = 'no mission';
  else if (m.kept) now = `“${m.kept}” (kept, not recorded yet)`;
  else now = 'no mission (not recording now)';
  const running = !!s && (s.mission !== null || (!s.recording && !!m.kept));
  const nameWhy = missionNameProblem(m.name);
  const startWhy = !m.canOperate
    ? 'missions need an operator token'
    : !m.robot
      ? 'pick a robot first'
      : m.busy
        ? 'waiting for the server'
        : (nameWhy ?? '');
  // End is refused only when the list shows the robot recording outside a mission; a robot
  // not being recorded (offline, or a failing data directory) may still have one kept.
  const endWhy = !m.canOperate
    ? 'missions need an operator token'
    : !m.robot
      ? 'pick a robot first'
      : m.busy
        ? 'waiting for the server'
        : s && s.recording && s.mission === null
          ? 'no mission runs'
          : '';
  return { now, running, startDisabled: startWhy !== '', endDisabled: endWhy !== '', startWhy, endWhy };
}
