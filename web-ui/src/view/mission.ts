// The Mission control of the drive panel: the selected robot's running mission (from the
// session list), a name field with Start mission (Enter in the field starts it too) and End
// mission, each disabled with the reason in its title when it cannot be used (a viewer token,
// no robot, an empty name, a call under way). The wiring (src/main.ts) calls the API and
// writes the server's answer or refusal into #mission-msg.
import type { MissionControlView } from '../mission';
import { setClass, setText } from './dom';

const $ = <T extends HTMLElement = HTMLElement>(id: string) => document.getElementById(id) as T;

/** The name typed, as typed. */
export function missionNameInput(): HTMLInputElement {
  return $<HTMLInputElement>('mission-name');
}

export function renderMission(v: MissionControlView, canOperate: boolean): void {
  const now = $('mission-now');
  setText(now, v.now);
  setClass(now, v.running ? 'mission-now running' : 'mission-now');
  const start = $<HTMLButtonElement>('mission-start');
  const end = $<HTMLButtonElement>('mission-end');
  const name = missionNameInput();
  if (start.disabled !== v.startDisabled) start.disabled = v.startDisabled;
  if (end.disabled !== v.endDisabled) end.disabled = v.endDisabled;
  // A viewer sees what runs but cannot type a name.
  if (name.disabled !== !canOperate) name.disabled = !canOperate;
  const startTitle = v.startWhy ? `Start mission: ${v.startWhy}` : v.running ? 'Ends the running mission and starts this one' : 'Record from now on into a file named after the mission';
  const endTitle = v.endWhy ? `End mission: ${v.endWhy}` : 'End the mission; recording goes on in a plain session file';
  if (start.title !== startTitle) start.title = startTitle;
  if (end.title !== endTitle) end.title = endTitle;
}

/** The line under the control: what the server answered ('ok') or why it refused ('err'). */
export function missionMessage(text: string, kind: '' | 'ok' | 'err' = ''): void {
  const msg = $('mission-msg');
  setText(msg, text);
  setClass(msg, kind ? `msg ${kind}` : 'msg');
}
