// The drive panel's readouts: whether this page drives, is ready, or why not (in words); the
// Arm button when re-arming is needed; the command asked beside the command the robot clamped
// (`cmd` from telemetry); the gamepad's state; and which controls a viewer does not get.
import type { Cmd } from '../drive';
import { setClass, setText } from './dom';

const $ = (id: string) => document.getElementById(id)!;

export interface DrivePanelModel {
  canOperate: boolean;
  driving: boolean;
  blocked: string[];
  stoppedWhy: string | null;
  needArm: boolean;
  latched: boolean;
  asked: Cmd;
  clamped: Cmd | undefined;
  gamepad: string;
  hasRobot: boolean;
  /** The turn rate allowed at the speed asked, and what limits it; undefined without RobotInfo. */
  turnLimit: { omegaMax: number; by: string } | undefined;
  /** Who engaged the e-stop (when the server says), and who this page is. */
  estopBy: string | null | undefined;
  me: string | undefined;
}

const f3 = (x: number | undefined) => (x === undefined || !Number.isFinite(x) ? '—' : (Math.abs(x) < 5e-4 ? 0 : x).toFixed(3));

export function renderDrivePanel(m: DrivePanelModel): void {
  const state = $('drive-state');
  let text: string;
  let cls: string;
  if (!m.canOperate) {
    text = 'READ-ONLY (viewer token)';
    cls = 'readonly';
  } else if (!m.hasRobot) {
    text = 'No robot picked';
    cls = 'blocked';
  } else if (m.latched) {
    text = 'E-STOPPED: release to continue';
    cls = 'blocked';
  } else if (m.blocked.length) {
    text = `NOT DRIVING: ${m.blocked[0]}`;
    cls = 'blocked';
  } else if (m.driving) {
    text = 'DRIVING';
    cls = 'driving';
  } else if (m.stoppedWhy) {
    text = `STOPPED: ${m.stoppedWhy}. Press again to drive.`;
    cls = 'blocked';
  } else {
    text = 'READY: hold a key, the pad, or LB + stick';
    cls = 'ready';
  }
  setText(state, text);
  setClass(state, `drive-state ${cls}`);
  $('arm').classList.toggle('hidden', !(m.canOperate && m.needArm && !m.latched && m.hasRobot));
  $('release').classList.toggle('hidden', !(m.canOperate && m.latched));
  setText(
    $('release'),
    m.estopBy && m.estopBy !== m.me ? `Release e-stop… (engaged by ${m.estopBy})` : 'Release e-stop…',
  );
  for (const id of ['pad', 'mark', 'drop-lease', 'gains-apply', 'speed-label', 'keys-hint', 'gamepad']) $(id).classList.toggle('hidden', !m.canOperate);
  $('pad').classList.toggle('disabled', m.blocked.length > 0 || m.latched);
  for (const id of ['kp', 'ki', 'kd']) ($(id) as HTMLInputElement).readOnly = !m.canOperate;
  setText($('asked-v'), f3(m.asked.v));
  setText($('asked-w'), f3(m.asked.omega));
  const cv = $('cmd-v');
  const cw = $('cmd-w');
  setText(cv, f3(m.clamped?.v));
  setText(cw, f3(m.clamped?.omega));
  const differs = (a: number, b: number | undefined) => b !== undefined && m.driving && Math.abs(a - b) > 1e-3;
  cv.classList.toggle('clamped', differs(m.asked.v, m.clamped?.v));
  cw.classList.toggle('clamped', differs(m.asked.omega, m.clamped?.omega));
  setText($('gamepad'), `Gamepad: ${m.gamepad}`);
  const tl = m.turnLimit;
  setText(
    $('turn-limit'),
    tl
      ? tl.omegaMax > 0
        ? `Turn allowed at this speed: ±${tl.omegaMax.toFixed(3)} rad/s (${tl.by})`
        : tl.by === 'turn limit'
          ? 'No turning in place: drive forward or back to turn'
          : 'No turning at this speed (wheel speed budget): slow down to turn'
      : '',
  );
}
