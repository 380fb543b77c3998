// The page's wiring: token and role, the fleet (polled robot list, one telemetry socket per
// robot), the robot picked (RobotInfo, its teleop socket when the role allows), the inputs and
// the drive loop with its safety rules, E-STOP / release / arm, marks, gains, missions, the
// recorder's health (a banner while recording fails), what the server says is wrong with a
// robot (its `problem`, e.g. two agents claiming its id), and the views.
// It also routes: /sessions and /sessions/{id} load the review page (src/review/) instead.
// Each concept lives in its own module; this file only connects them.
import './styles.css';
import { Api, ApiError } from './api';
import { chainJointAngles, turnLimitAt } from './chain';
import { DriveController, type Cmd } from './drive';
import { pollGamepads, GamepadDriver } from './input/gamepad';
import { Joystick } from './input/joystick';
import { attachKeyboard, isTextEntry, KeyboardState } from './input/keyboard';
import { mix, NEUTRAL, scaleFromLimits, toCommand } from './input/mix';
import { LatencyTracker } from './latency';
import { missionControl, missionNameProblem, missionOf } from './mission';
import { Previewer } from './preview';
import { RecorderAlert } from './recorder';
import { RobotModel } from './robot';
import { TelemetryLink } from './telemetry';
import { TeleopLink } from './teleop';
import { parseRoute } from './review/route';
import { adoptToken, sessionTokenStore } from './token';
import { DEFAULT_GEOMETRY, type LeaseView, type MarkAnswer, type RobotSummary, type ServerStats, type SessionInfo, type WhoAmI } from './types';
import { Banners } from './view/banners';
import { renderDrivePanel } from './view/drivepanel';
import { FleetList } from './view/fleet';
import { JointsPanel } from './view/joints';
import { missionMessage, missionNameInput, renderMission } from './view/mission';
import { PathView } from './view/path';
import { renderStatus, STALE_MS } from './view/status';
import { askForToken } from './view/tokenprompt';

/** How often the drive loop runs (the frame scheduler keeps 20-50 Hz on top of it). */
const TICK_MS = 10;
/** A failed E-STOP POST is sent again by itself this many times, ESTOP_RETRY_MS apart. */
const ESTOP_RETRIES = 10;
const ESTOP_RETRY_MS = 1000;
const ROBOTS_POLL_MS = 1000;
/** Teleop handshakes failed in a row before the page says so in a banner. */
const TELEOP_REFUSALS_SHOWN = 2;
/** How often the recorder's health and the session list (the missions) are read, while the
 * page is visible. */
const RECORDER_POLL_MS = 3000;

const $ = <T extends HTMLElement = HTMLElement>(id: string) => document.getElementById(id) as T;

class App {
  private readonly api: Api;
  private who: WhoAmI | undefined;
  private whoMissing = false;
  private readonly models = new Map<string, RobotModel>();
  private readonly telemetry = new Map<string, TelemetryLink>();
  private readonly marks = new Map<string, MarkAnswer[]>();
  private selected: string | undefined;
  /** A robot list request is under way: the next poll waits for it. */
  private robotsInFlight = false;
  /** The robot each open dialog was opened for (and names): the one it acts on. */
  private releaseFor: string | undefined;
  /** The e-stop epoch of `releaseFor` when the release dialog opened: the e-stop the operator
   * looked at, the only one its confirmation releases (undefined from an older server). */
  private releaseEpoch: number | undefined;
  /** When the release dialog opened (`performance.now()`). */
  private releaseOpenedAt = 0;
  private markFor: string | undefined;
  /** The robot whose gains the gain inputs hold (read from its RobotInfo, or typed since it
   * was picked); Apply sends them to no other. */
  private gainsFor: string | undefined;
  /** The problem banner's text now (also after the operator dismissed it). */
  private problemShown: string | undefined;
  private teleop: TeleopLink | undefined;
  private lease: { lease: LeaseView | null; you: boolean } | undefined;
  /** This page's own arm latch, per robot: the robots it saw e-stopped (or e-stopped itself)
   * and the operator has not armed again since. Each stays disarmed here until ARM, whichever
   * robot is picked meanwhile. */
  private readonly disarmed = new Set<string>();
  private readonly latency = new LatencyTracker();
  private readonly keyboard = new KeyboardState();
  private readonly gamepad = new GamepadDriver();
  private gamepadAxes = NEUTRAL;
  private gamepadWhy = 'none';
  private readonly joystick: Joystick;
  private readonly drive: DriveController;
  private readonly banners = new Banners($('banners'));
  private readonly path: PathView;
  private readonly joints = new JointsPanel($('joints'));
  private readonly fleet: FleetList;
  private speed = 0.5;
  private readonly previewer: Previewer;
  private infoMissing = false;
  /** Each robot's E-STOP presses so far (its automatic resends belong to the newest). */
  private readonly estopPresses = new Map<string, number>();
  /** The pending retry of each robot's RobotInfo read. */
  private readonly infoRetry = new Map<string, ReturnType<typeof setTimeout>>();
  /** The session list as last read (undefined until then): each robot's mission. */
  private sessions: SessionInfo[] | undefined;
  /** The newest recorder reading asked; older answers are dropped. */
  private recorderSeq = 0;
  private recorderInFlight = false;
  private readonly recorderAlert = new RecorderAlert();
  /** A mission call is under way. */
  private missionBusy = false;
  /** Per robot: a mission this page started that the server kept without a file (503). */
  private readonly keptMissions = new Map<string, string>();

  constructor(token: string) {
    this.api = new Api(token, undefined, () => this.tokenRefused());
    this.path = new PathView($<HTMLCanvasElement>('pathview'), DEFAULT_GEOMETRY);
    this.path.onFollowChange = (on) => this.showFollow(on);
    this.previewer = new Previewer((cmd) => (this.selected ? this.api.preview(this.selected, cmd) : Promise.resolve(undefined)));
    this.fleet = new FleetList($('fleet'), (id) => this.select(id));
    this.joystick = new Joystick($('pad'), $('knob'), () => this.tick());
    this.drive = new DriveController({
      send: (c: Cmd) => this.teleop?.drive(c.v, c.omega) ?? false,
      forgetInputs: () => {
        this.keyboard.forget();
        this.joystick.forget();
        this.gamepad.forget();
        this.gamepadAxes = NEUTRAL;
      },
      now: () => performance.now(),
    });
    this.bindControls();
    attachKeyboard(window, this.keyboard, {
      changed: () => this.tick(),
      estop: () => void this.estop(),
      mark: () => this.openMark(),
      canDrive: () => this.canOperate && this.selected !== undefined,
    });
    // Space must never click a focused button on its keyup.
    window.addEventListener('keyup', (e) => {
      if (e.code === 'Space' && !isTextEntry(e.target)) e.preventDefault();
    });
    window.addEventListener('blur', () => this.drive.stopAndForget('the window lost focus'));
    document.addEventListener('visibilitychange', () => {
      if (document.visibilityState !== 'visible') this.drive.stopAndForget('the page was hidden');
      // The recorder is not polled while hidden: read it again at once when shown (unless a
      // reading is under way: requests must not queue up ahead of an E-STOP).
      else if (!this.recorderInFlight) void this.pollRecorder();
    });
    window.addEventListener('gamepaddisconnected', () => this.drive.stopAndForget('the gamepad was disconnected'));
    window.addEventListener('pagehide', () => this.drive.stopAndForget('the page closed'));
    setInterval(() => this.tick(), TICK_MS);
    setInterval(() => this.render(), 100);
    (window as unknown as { msmr: unknown }).msmr = this.debugHook();
    void this.start();
  }

  private get canOperate(): boolean {
    return !this.who || this.who.role !== 'viewer';
  }

  private async start(): Promise<void> {
    try {
      this.who = await this.api.whoami();
    } catch (e) {
      if (e instanceof ApiError && e.missing) {
        this.whoMissing = true;
        this.banners.set('whoami', 'warn', 'This server has no /api/whoami yet: the page cannot tell your role and shows every control; the server still refuses what your token may not do.');
      } else if (!(e instanceof ApiError && e.status === 401)) {
        this.banners.set('whoami', 'error', `Cannot ask who you are: ${(e as Error).message}`);
      }
    }
    ($('estop') as HTMLButtonElement).disabled = !this.canOperate;
    if (!this.canOperate) $('estop').title = 'E-STOP needs an operator token';
    await this.pollRobots();
    setInterval(() => {
      if (!this.robotsInFlight) void this.pollRobots();
    }, ROBOTS_POLL_MS);
    void this.pollRecorder();
    setInterval(() => {
      if (document.visibilityState === 'visible' && !this.recorderInFlight) void this.pollRecorder();
    }, RECORDER_POLL_MS);
  }

  private tokenRefused(): void {
    sessionTokenStore().clear();
    askForToken('The server refused this token (401). Paste a valid one.');
  }

  // --- fleet ---------------------------------------------------------------------------

  /** One at a time: on a slow server, polls started every second while the earlier ones hang
   * would fill the browser's connection pool for the host (six on HTTP/1.1), and the E-STOP
   * POST would queue behind them until it timed out. */
  private async pollRobots(): Promise<void> {
    if (this.robotsInFlight) return;
    this.robotsInFlight = true;
    const asked = performance.now();
    let list: RobotSummary[];
    try {
      list = await this.api.robots();
      this.banners.clear('robots');
    } catch (e) {
      this.banners.set('robots', 'error', `Cannot list robots: ${(e as Error).message}`);
      return;
    } finally {
      this.robotsInFlight = false;
    }
    for (const r of list) {
      let m = this.models.get(r.id);
      if (!m) {
        m = new RobotModel(r.id);
        this.models.set(r.id, m);
        this.telemetry.set(
          r.id,
          new TelemetryLink(r.id, this.token, {
            state: (s, at) => this.onState(r.id, s, at),
            link: () => {},
            closed: () => {},
          }),
        );
      }
      m.summary = r;
    }
    for (const [id, link] of this.telemetry)
      if (!list.some((r) => r.id === id)) {
        link.stop();
        this.telemetry.delete(id);
        this.models.delete(id);
        if (this.selected === id) this.select(undefined);
      }
    if (this.selected === undefined && list.length) this.select(list[0].id);
    const sel = this.selected && this.models.get(this.selected);
    if (sel && sel.summary?.estop?.latched) this.sawEstop();
    this.showProblem();
    this.checkReleaseDialog(asked);
  }

  /** Closes the release dialog if its robot was e-stopped again since it opened: confirming
   * would release an e-stop the operator never looked at (the server refuses that too). A
   * robot list asked for before the dialog opened tells what the operator was looking at
   * (the list comes once a second, the e-stop's state at once): its epoch is taken, never
   * counted as newer. */
  private checkReleaseDialog(asked: number): void {
    const d = $<HTMLDialogElement>('release-dialog');
    const id = this.releaseFor;
    if (!d.open || !id) return;
    const now = this.models.get(id)?.summary?.estop?.epoch;
    if (now === undefined || (this.releaseEpoch !== undefined && now <= this.releaseEpoch)) return;
    if (asked <= this.releaseOpenedAt || this.releaseEpoch === undefined) {
      this.releaseEpoch = now;
      return;
    }
    d.close('cancel');
    this.banners.set(
      `estop:${id}`,
      'warn',
      `${id} was e-stopped again while the release dialog was open: nothing was released. Find out why, then release again.`,
    );
  }

  /** The server's word on what is wrong with the robot picked (two agents claiming its id: it
   * refuses to drive it and its telemetry mixes two robots), as a banner while it lasts. Set
   * only when the text changes, so a dismissed banner stays dismissed until then. */
  private showProblem(): void {
    const id = this.selected;
    const problem = id ? this.models.get(id)?.summary?.problem : undefined;
    const text = id && problem ? `Problem with ${id}: ${problem}` : undefined;
    if (text === this.problemShown) return;
    this.problemShown = text;
    if (text) this.banners.set('problem', 'error', text);
    else this.banners.clear('problem');
  }

  private get token(): string {
    return sessionTokenStore().get() ?? '';
  }

  private onState(id: string, s: import('./types').RobotState, at: number): void {
    const m = this.models.get(id);
    if (!m) return;
    m.ingest(s, at);
    if (id !== this.selected) return;
    this.latency.state(s, at);
    if (s.mode === 'estop') this.sawEstop();
    else if (this.drive.isBlockedBy('estop') && !m.summary?.estop?.latched) this.drive.setBlocker('estop', false);
  }

  /** The robot is e-stopped: stop, and stay disarmed until the operator arms again. */
  private sawEstop(): void {
    if (this.selected) this.disarmed.add(this.selected);
    this.drive.setBlocker('estop', true, 'the robot is e-stopped');
  }

  private select(id: string | undefined): void {
    if (id === this.selected) return;
    this.drive.stopAndForget('another robot was picked');
    // A dialog names the robot it was opened for: it must not stay open over another one.
    this.closeDialogs(id);
    this.teleop?.stop();
    this.teleop = undefined;
    this.lease = undefined;
    this.latency.reset();
    this.previewer.clear();
    this.selected = id;
    this.drive.setBlocker('estop', false);
    this.drive.setBlocker('lease', false);
    this.infoMissing = false;
    this.banners.clear('info');
    this.banners.clear('teleop');
    missionMessage('');
    const m = id ? this.models.get(id) : undefined;
    this.path.setModel(m, m?.info?.geometry ?? DEFAULT_GEOMETRY);
    this.path.setMarks(id ? (this.marks.get(id) ?? []) : []);
    this.renderMarks();
    // Nothing of the previous robot's RobotInfo stays on show (render() shows this one's only
    // once it has one), and its gains cannot be applied to this one.
    this.clearGains();
    this.joints.setLimits(m?.info?.limits.joint_max ?? 0, m ? this.turnLimitAngles(m) : []);
    if (id && m?.info) this.showGains(id, m.info.gains);
    this.showProblem();
    if (!id) return;
    void this.loadInfo(id);
    if (this.canOperate) this.openTeleop(id);
  }

  private async loadInfo(id: string): Promise<void> {
    const m = this.models.get(id);
    if (!m) return;
    try {
      const info = await this.api.info(id);
      m.info = info;
      if (id !== this.selected) return;
      this.banners.clear('info');
      this.path.setModel(m, info.geometry);
      this.joints.setLimits(info.limits.joint_max, this.turnLimitAngles(m));
      this.showGains(id, info.gains);
    } catch (e) {
      if (id !== this.selected) return;
      if (e instanceof ApiError && e.missing) {
        this.infoMissing = true;
        this.banners.set('info', 'warn', `No RobotInfo for ${id} (${e.message}): drawing with the default geometry (Table 1), ±45° stops; gains in force unknown.`);
      } else {
        this.banners.set('info', 'warn', `RobotInfo of ${id} not available yet: ${(e as Error).message}. Retrying.`);
        // One retry at a time per robot, however often it is picked again meanwhile.
        clearTimeout(this.infoRetry.get(id));
        this.infoRetry.set(
          id,
          setTimeout(() => {
            this.infoRetry.delete(id);
            if (this.selected === id && !m.info) void this.loadInfo(id);
          }, 3000),
        );
      }
    }
  }

  private turnLimitAngles(m: RobotModel): number[] {
    const info = m.info;
    if (!info?.limits.curvature_max) return [];
    return chainJointAngles(info.limits.curvature_max, info.modules, info.geometry);
  }

  // --- the recorder: its health and the missions ------------------------------------------

  /** Reads /api/stats (the banner while recording fails) and /api/sessions (each robot's
   * mission). Only the newest call's answers are used, so a reading asked before a mission
   * call cannot undo what the call changed. */
  private async pollRecorder(): Promise<void> {
    const seq = ++this.recorderSeq;
    this.recorderInFlight = true;
    const [stats, sessions] = await Promise.allSettled([this.api.stats(), this.api.sessions()]);
    if (seq !== this.recorderSeq) return;
    this.recorderInFlight = false;
    // A failed reading changes nothing: the robots' poll already says when the server is gone.
    if (stats.status === 'fulfilled') this.showRecorder(stats.value);
    if (sessions.status === 'fulfilled' && Array.isArray(sessions.value)) {
      this.sessions = sessions.value;
      // Once a robot is recorded again, the list says what runs.
      for (const id of this.keptMissions.keys()) if (missionOf(this.sessions, id).recording) this.keptMissions.delete(id);
    }
  }

  private showRecorder(stats: ServerStats): void {
    const next = this.recorderAlert.update(stats.recorder);
    if (next === null) this.banners.clear('recorder');
    else if (next !== undefined) this.banners.set('recorder', 'warn', next, undefined, () => this.recorderAlert.dismiss());
  }

  private async startMission(): Promise<void> {
    const id = this.selected;
    if (!id || !this.canOperate || this.missionBusy) return;
    const input = missionNameInput();
    const name = input.value.trim();
    const why = missionNameProblem(name);
    if (why) {
      missionMessage(`Not started: ${why}.`, 'err');
      return;
    }
    this.missionBusy = true;
    missionMessage('Starting…');
    this.keptMissions.delete(id);
    try {
      const a = await this.api.startMission(id, name);
      missionMessage(`Mission “${a.mission}” started: recording into ${a.session ?? '(the next file, when the robot is back)'}.`, 'ok');
      input.value = '';
      // Give the arrow keys back to driving.
      input.blur();
    } catch (e) {
      // The recorder could not open the mission's file: the server keeps the mission and
      // records it once it can.
      if (e instanceof ApiError && e.status === 503 && /kept/.test(e.message)) this.keptMissions.set(id, name);
      missionMessage(this.missionRefusal(e), 'err');
    } finally {
      this.missionBusy = false;
      await this.pollRecorder();
    }
  }

  private async endMission(): Promise<void> {
    const id = this.selected;
    if (!id || !this.canOperate || this.missionBusy) return;
    this.missionBusy = true;
    missionMessage('Ending…');
    // Ended or refused (none runs): either way no mission is kept any more.
    this.keptMissions.delete(id);
    try {
      const a = await this.api.endMission(id);
      missionMessage(`Mission “${a.mission}” ended${a.closed ? ` (${a.closed})` : ''}; recording goes on in a plain session file.`, 'ok');
    } catch (e) {
      missionMessage(this.missionRefusal(e), 'err');
    } finally {
      this.missionBusy = false;
      await this.pollRecorder();
    }
  }

  /** The server's own words; a 503 is the recorder failing, not a refusal to drive. */
  private missionRefusal(e: unknown): string {
    const why = (e as Error).message;
    if (e instanceof ApiError && e.status === 503) return `Recording problem: ${why}`;
    return `Refused: ${why}`;
  }

  // --- teleop ----------------------------------------------------------------------------

  private openTeleop(id: string): void {
    this.teleop = new TeleopLink(id, this.token, {
      lease: (lease, you) => {
        this.lease = { lease, you };
        // Held by someone this socket cannot take it from (another person's teleop socket, or
        // an admin's override): stop, and drop what is held, so that nothing starts by itself
        // when the lease frees. An autonomy client's (api) lease is taken by driving.
        const admin = this.who?.role === 'admin';
        const locked = !!lease && !you && (lease.source === 'teleop' || (!!lease.until_released && !admin));
        if (id === this.selected)
          this.drive.setBlocker('lease', locked, lease ? `${lease.holder} holds the lease` : 'another holder has the lease');
        // The fleet list shows the news at once rather than at the next poll.
        const m = this.models.get(id);
        if (m?.summary) m.summary = { ...m.summary, lease };
      },
      arm: () => {},
      error: (msg) => {
        this.banners.set('teleop', 'warn', `The server refused a drive frame: ${msg}`);
      },
      link: () => {},
      opened: () => this.banners.clear('teleop-closed'),
      closed: (_why, unopened) => {
        this.drive.stopAndForget('the teleop socket closed');
        this.lease = undefined;
        // A refused handshake reaches the page as a bare 1006, whatever the server answered:
        // say what it may be once it is not a passing hiccup.
        if (unopened >= TELEOP_REFUSALS_SHOWN)
          this.banners.set(
            'teleop-closed',
            'error',
            `The teleop socket of ${id} keeps failing to connect (the browser does not say why): the server may be at its WebSocket limit, refuse this page's origin or token, or be unreachable. Driving is off until it connects.`,
          );
      },
      sent: (seq, at) => this.latency.sent(seq, at),
    });
  }

  // --- the drive loop ---------------------------------------------------------------------

  private tick(): void {
    const now = performance.now();
    const pad = this.gamepad.read(pollGamepads());
    if (pad.disconnected) this.drive.stopAndForget('the gamepad was disconnected');
    if (pad.estop) void this.estop();
    // A pad drives only the page that has the focus: some browsers keep updating pads in a
    // window that lost it (no blur reaches the page then), where the operator's keys, E-STOP
    // on Space included, go elsewhere. Once the focus is back, the deadman must be let go and
    // pressed again. (B still e-stops from an unfocused page.)
    const focused = document.hasFocus();
    if (!focused) this.gamepad.forget();
    this.gamepadAxes = pad.live && focused ? pad.axes : NEUTRAL;
    this.gamepadWhy = !this.gamepad.connected
      ? 'none'
      : !focused
        ? 'the page is not focused: click it, then press LB again'
        : pad.live
          ? `driving (${this.gamepad.id.slice(0, 30)})`
          : pad.why;

    const sel = this.selected;
    const link = sel ? this.telemetry.get(sel) : undefined;
    const t = this.teleop;
    this.drive.setBlocker('role', !this.canOperate, 'this token may only watch');
    this.drive.setBlocker('robot', !sel, 'no robot picked');
    this.drive.setBlocker('socket', this.canOperate && !!sel && !t?.open, 'the teleop socket is not connected');
    this.drive.setBlocker(
      'stale',
      !!sel && (!link || link.state.kind !== 'open' || link.silenceMs(now) > STALE_MS),
      `no telemetry for ${STALE_MS} ms`,
    );
    const serverDisarmed = !!t && t.serverHasArm && !t.serverArmed;
    this.drive.setBlocker(
      'disarmed',
      !this.localArmed() || serverDisarmed,
      `disarmed${serverDisarmed && t?.armWhy ? ` (${t.armWhy})` : ' after an e-stop'}: press ARM`,
    );
    const m = sel ? this.models.get(sel) : undefined;
    this.drive.setBlocker('offline', !!m?.summary && !m.summary.online, 'the robot is offline');

    // Input pressed while blocked is dropped, so nothing starts by itself when it clears.
    if (this.drive.blocked && (this.keyboard.active || this.joystick.active || this.gamepadAxes !== NEUTRAL)) {
      this.keyboard.forget();
      this.joystick.forget();
      this.gamepad.forget();
      this.gamepadAxes = NEUTRAL;
    }
    const axes = mix([this.keyboard.axes(), this.joystick.axes, this.gamepadAxes]);
    const asked = toCommand(axes, scaleFromLimits(m?.info?.limits), this.speed);
    this.drive.update(asked);
    this.previewer.tick(this.drive.scheduler.driving ? asked : null, now);
    this.path.setPreview(this.previewer.paths);
  }

  // --- commands ---------------------------------------------------------------------------

  /** E-stops `target` (a retry's robot), else the robot picked. A POST that does not get
   * through (the server unreachable, or a 5xx) is sent again by itself, every second for
   * ESTOP_RETRIES seconds, as long as no newer press of this robot's E-STOP took over; the
   * banner says so, and keeps its Retry. */
  private async estop(target?: string, attempt = 0): Promise<void> {
    this.drive.stopAndForget('E-STOP pressed');
    const id = target ?? this.selected;
    if (!id) {
      this.banners.set('estop', 'estop', 'E-STOP: no robot is picked. Pick one in the fleet list.');
      return;
    }
    if (!this.canOperate) {
      this.banners.set('estop', 'error', 'E-STOP needs an operator token: this one may only watch.');
      return;
    }
    this.disarmed.add(id);
    // Each robot's e-stop has a banner of its own: another robot's news never hides it.
    const banner = `estop:${id}`;
    const press = attempt === 0 ? (this.estopPresses.get(id) ?? 0) + 1 : (this.estopPresses.get(id) ?? 0);
    this.estopPresses.set(id, press);
    try {
      await this.api.estop(id);
      this.banners.clear(banner);
      this.banners.clear('estop');
    } catch (e) {
      const status = e instanceof ApiError ? e.status : 0;
      // 503: latched in the server, the network has not taken it yet (it keeps sending).
      const latched = status === 503;
      const again = (status === 0 || status >= 500) && attempt < ESTOP_RETRIES;
      const what = latched
        ? `E-STOP of ${id} is latched in the server, but the network has not taken it yet: ${(e as Error).message}.`
        : `E-STOP of ${id} FAILED: ${(e as Error).message}.`;
      const next = again ? ' Sending it again every second.' : '';
      this.banners.set(banner, 'estop', `${what}${next} Stop the robot another way if it moves!`, {
        label: `Retry E-STOP of ${id}`,
        // The robot that failed to stop, whichever is picked by then.
        run: () => void this.estop(id),
      });
      if (again)
        setTimeout(() => {
          // A newer press (or its Retry) runs its own attempts.
          if (this.estopPresses.get(id) === press) void this.estop(id, attempt + 1);
        }, ESTOP_RETRY_MS);
    }
  }

  /** Releases the e-stop of `id`: the robot the dialog named, whatever is picked now. */
  private async release(id: string, epoch: number | undefined): Promise<void> {
    try {
      const answer = await this.api.release(id, epoch);
      const banner = `estop:${id}`;
      if (answer.confirmed === false) {
        this.banners.set(banner, 'warn', `E-stop of ${id} released, but the robot has not confirmed it yet: it stays stopped until it does.`);
      } else {
        this.banners.set(banner, 'info', `E-stop of ${id} released. The robot stays still until you press ARM and drive.`);
      }
    } catch (e) {
      this.banners.set(`estop:${id}`, 'error', `Release of ${id} refused: ${(e as Error).message}`);
    }
  }

  /** Whether the operator must press ARM before driving the robot picked (this page's latch,
   * or the teleop socket's after an e-stop). */
  private needsArm(): boolean {
    const t = this.teleop;
    return !this.localArmed() || (!!t && t.serverHasArm && !t.serverArmed);
  }

  /** Whether the robot picked is armed as far as this page is concerned. */
  private localArmed(): boolean {
    return !this.selected || !this.disarmed.has(this.selected);
  }

  private arm(): void {
    const m = this.selected ? this.models.get(this.selected) : undefined;
    if (m?.state?.mode === 'estop' || m?.summary?.estop?.latched) return;
    if (this.selected) this.disarmed.delete(this.selected);
    // The refusals said before the e-stop are old news.
    this.banners.clear('teleop');
    if (this.teleop?.serverHasArm) this.teleop.arm();
    this.drive.setBlocker('estop', false);
    this.tick();
  }

  private openRelease(): void {
    const id = this.selected;
    if (!id) return;
    const d = $<HTMLDialogElement>('release-dialog');
    this.releaseFor = id;
    this.releaseEpoch = this.models.get(id)?.summary?.estop?.epoch;
    // The list is polled once a second, the e-stop shows at once: ask now, so that the epoch
    // is the e-stop on screen (a list asked for before this moment is taken as such, see
    // `checkReleaseDialog`; `pollRobots` notes when it asked before it waits).
    void this.pollRobots();
    this.releaseOpenedAt = performance.now();
    $('release-robot').textContent = id;
    d.returnValue = '';
    this.forgetKeys();
    // Not modal: E-STOP stays reachable.
    if (!d.open) d.show();
    $('release-cancel').focus();
  }

  private openMark(): void {
    const id = this.selected;
    if (!this.canOperate || !id) return;
    const d = $<HTMLDialogElement>('mark-dialog');
    if (d.open) return;
    this.markFor = id;
    $('mark-robot').textContent = id;
    ($('mark-note') as HTMLInputElement).value = '';
    d.returnValue = '';
    // Keys held when M was pressed stop driving: the operator is typing now. (Focus entering
    // the note forgets them too; this does it whatever takes the focus.)
    this.forgetKeys();
    // Not modal: E-STOP stays reachable while typing the note.
    d.show();
    $('mark-note').focus();
  }

  /** Drops the held drive keys at once; the drive loop sends its zero frame. */
  private forgetKeys(): void {
    if (!this.keyboard.active) return;
    this.keyboard.forget();
    this.tick();
  }

  /** Closes the dialogs opened for another robot than `next` (now picked), acting on none. */
  private closeDialogs(next: string | undefined): void {
    const picked = next ?? 'no robot';
    const release = $<HTMLDialogElement>('release-dialog');
    if (release.open) {
      release.close('cancel');
      this.banners.set('dialog', 'info', `The release dialog of ${this.releaseFor} was closed because ${picked} was picked: nothing was released.`);
    }
    const mark = $<HTMLDialogElement>('mark-dialog');
    if (mark.open) {
      mark.close('cancel');
      this.banners.set('dialog', 'info', `The mark for ${this.markFor} was not saved: ${picked} was picked.`);
    }
  }

  /** Records a mark on `id`: the robot the dialog was opened for, whatever is picked now. */
  private async saveMark(id: string, note: string): Promise<void> {
    try {
      const mk = await this.api.mark(id, note);
      const list = this.marks.get(id) ?? [];
      list.push(mk);
      if (list.length > 200) list.shift();
      this.marks.set(id, list);
      this.path.setMarks(list);
      this.renderMarks();
      this.banners.set('mark', 'info', `Marked ${id} at x ${mk.x.toFixed(3)} m, y ${mk.y.toFixed(3)} m${mk.note ? `: “${mk.note}”` : ''}.`);
    } catch (e) {
      if (e instanceof ApiError && (e.status === 405 || (e.status === 404 && /no endpoint/i.test(e.message)))) {
        this.banners.set('mark', 'warn', `This server cannot record marks yet (POST /api/robots/{id}/mark: ${e.message}).`);
      } else {
        this.banners.set('mark', 'error', `Mark not recorded: ${(e as Error).message}`);
      }
    }
  }

  private renderMarks(): void {
    const ul = $('marks');
    const list = (this.selected && this.marks.get(this.selected)) || [];
    ul.replaceChildren(
      ...list
        .slice(-8)
        .reverse()
        .map((mk) => {
          const li = document.createElement('li');
          li.textContent = `⚑ (${mk.x.toFixed(2)}, ${mk.y.toFixed(2)}) ${mk.note}`;
          return li;
        }),
    );
  }

  /** The gains of `id` in force, and in the inputs (unless one is being edited); only for
   * the robot picked. */
  private showGains(id: string, g: { kp: number; ki: number; kd: number }): void {
    if (id !== this.selected) return;
    $('gains-now').textContent = `Kp ${g.kp} · Ki ${g.ki} · Kd ${g.kd}`;
    for (const k of ['kp', 'ki', 'kd'] as const) {
      const input = $<HTMLInputElement>(k);
      if (document.activeElement !== input) input.value = String(g[k]);
    }
    this.gainsFor = id;
  }

  /** No gains shown or in the inputs: none are known for the robot picked yet. */
  private clearGains(): void {
    $('gains-now').textContent = '—';
    for (const k of ['kp', 'ki', 'kd']) $<HTMLInputElement>(k).value = '';
    const msg = $('gains-msg');
    msg.textContent = '';
    msg.className = 'msg';
    this.gainsFor = undefined;
  }

  private async applyGains(): Promise<void> {
    const id = this.selected;
    if (!id) return;
    const msg = $('gains-msg');
    // Only this call's robot hears of it: another may be picked while it runs.
    const say = (text: string, cls = '') => {
      if (this.selected !== id) return;
      msg.textContent = text;
      msg.className = cls ? `msg ${cls}` : 'msg';
    };
    if (this.gainsFor !== id) {
      say(`The gains of ${id} are not known yet: wait for its RobotInfo, or type all three.`, 'err');
      return;
    }
    // An empty field is no gain (Number('') would be 0).
    const read = (k: string) => {
      const text = $<HTMLInputElement>(k).value.trim();
      return text === '' ? NaN : Number(text);
    };
    const g = { kp: read('kp'), ki: read('ki'), kd: read('kd') };
    if (![g.kp, g.ki, g.kd].every((x) => Number.isFinite(x) && x >= 0 && x <= 1000)) {
      say('Gains must be numbers from 0 to 1000.', 'err');
      return;
    }
    say('Sending…');
    try {
      await this.api.gains(id, g);
      say('Sent; reading back the gains in force…');
      // The robot applies them on its own time: read RobotInfo back to show what is in force.
      for (let i = 0; i < 10; i++) {
        await new Promise((r) => setTimeout(r, 200));
        const info = await this.api.info(id).catch(() => undefined);
        if (!info) break;
        const m = this.models.get(id);
        if (m) m.info = info;
        if (info.gains.kp === g.kp && info.gains.ki === g.ki && info.gains.kd === g.kd) {
          this.showGains(id, info.gains);
          say(`In force: Kp ${info.gains.kp}, Ki ${info.gains.ki}, Kd ${info.gains.kd}`, 'ok');
          return;
        }
      }
      say(this.infoMissing ? 'Sent (this server cannot show the gains in force).' : 'Sent, but RobotInfo does not show them yet.');
    } catch (e) {
      const why = (e as Error).message;
      say(e instanceof ApiError && e.status === 409 && !/lease/.test(why) ? `Refused: ${why} (someone else holds the lease)` : `Refused: ${why}`, 'err');
    }
  }

  // --- controls and rendering -------------------------------------------------------------

  private bindControls(): void {
    // E-STOP fires on the press itself, not on the release that completes a click; a click
    // (Enter or Space on the focused button, or a press that came too early) posts too.
    let pressedAt = -Infinity;
    $('estop').addEventListener('pointerdown', (e) => {
      if (e.button !== 0 && e.pointerType === 'mouse') return;
      pressedAt = performance.now();
      void this.estop();
    });
    $('estop').addEventListener('click', () => {
      if (performance.now() - pressedAt > 1000) void this.estop();
    });
    $('arm').addEventListener('click', () => this.arm());
    $('release').addEventListener('click', () => this.openRelease());
    $<HTMLDialogElement>('release-dialog').addEventListener('close', () => {
      const [id, epoch] = [this.releaseFor, this.releaseEpoch];
      this.releaseFor = this.releaseEpoch = undefined;
      if ($<HTMLDialogElement>('release-dialog').returnValue === 'confirm' && id) void this.release(id, epoch);
    });
    $('release-cancel').addEventListener('click', () => $<HTMLDialogElement>('release-dialog').close('cancel'));
    $('mark-cancel').addEventListener('click', () => $<HTMLDialogElement>('mark-dialog').close('cancel'));
    $('mark').addEventListener('click', () => this.openMark());
    $<HTMLDialogElement>('mark-dialog').addEventListener('close', () => {
      const id = this.markFor;
      this.markFor = undefined;
      const d = $<HTMLDialogElement>('mark-dialog');
      if (d.returnValue === 'save' && id) void this.saveMark(id, $<HTMLInputElement>('mark-note').value.trim());
    });
    $('drop-lease').addEventListener('click', async () => {
      if (!this.selected) return;
      this.drive.stopAndForget('the lease was given up');
      await this.api.dropLease(this.selected).catch((e) => this.banners.set('lease', 'error', (e as Error).message));
    });
    $('mission-form').addEventListener('submit', (e) => {
      e.preventDefault();
      void this.startMission();
    });
    $('mission-end').addEventListener('click', () => void this.endMission());
    // Start follows the name as it is typed (not only at the next render).
    $('mission-name').addEventListener('input', () => this.renderMissionControl());
    $('gains').addEventListener('submit', (e) => {
      e.preventDefault();
      void this.applyGains();
    });
    // Typed since this robot was picked (the inputs were emptied then): meant for it.
    $('gains').addEventListener('input', () => {
      this.gainsFor = this.selected;
    });
    const speed = $<HTMLInputElement>('speed');
    const showSpeed = () => {
      this.speed = Number(speed.value) / 100;
      $('speed-out').textContent = `${speed.value}%`;
    };
    speed.addEventListener('input', showSpeed);
    showSpeed();
    $('view-follow').addEventListener('click', () => this.showFollow(!this.path.follow, true));
    $('view-fit').addEventListener('click', () => {
      this.showFollow(false, true);
      this.path.fit();
    });
    $('view-zoom-in').addEventListener('click', () => this.path.zoom(1.5));
    $('view-zoom-out').addEventListener('click', () => this.path.zoom(1 / 1.5));
    $<HTMLSelectElement>('trace-length').addEventListener('change', (e) => {
      const sel = e.target as HTMLSelectElement;
      this.path.setTraceSeconds(Number(sel.value));
      // Give the arrow keys back to driving.
      sel.blur();
    });
    this.path.setTraceSeconds(Number($<HTMLSelectElement>('trace-length').value));
    $('trace-clear').addEventListener('click', () => {
      const m = this.selected ? this.models.get(this.selected) : undefined;
      m?.clearTraces();
      this.path.invalidate();
    });
  }

  private showFollow(on: boolean, apply = false): void {
    if (apply) this.path.setFollow(on);
    const b = $('view-follow');
    b.classList.toggle('on', on);
    b.setAttribute('aria-pressed', String(on));
  }

  private render(): void {
    const now = performance.now();
    const id = this.selected;
    const m = id ? this.models.get(id) : undefined;
    const link = id ? this.telemetry.get(id) : undefined;
    const s = m?.state;
    const stale = !!link && (link.silenceMs(now) > STALE_MS || link.state.kind !== 'open');
    const online = m?.summary ? m.summary.online : !!s;
    const latched = s?.mode === 'estop' || !!m?.summary?.estop?.latched;
    const lat = this.latency.summary(now);
    renderStatus(
      {
        robot: id,
        mode: !id ? 'none' : !online ? 'offline' : latched ? 'estop' : !s || stale ? 'stale' : s.mode,
        lease: this.lease ? this.lease.lease : m?.summary?.lease,
        leaseIsMe: !!this.lease?.you,
        telemetry: link?.state,
        teleop: this.teleop?.state,
        rateHz: link ? link.rate.rate(now) : 0,
        rtt: lat.rtt,
        apply: lat.apply,
        who: this.who,
        whoMissing: this.whoMissing,
        estopBy: m?.summary?.estop?.by,
      },
      now,
    );
    renderDrivePanel({
      canOperate: this.canOperate,
      driving: this.drive.scheduler.driving,
      blocked: this.drive.blockReasons().filter((r) => r !== 'the robot is e-stopped'),
      stoppedWhy: this.drive.stoppedWhy,
      needArm: this.needsArm(),
      latched,
      asked: this.drive.asked,
      // The robot's clamped command only while its states come: a stale one is no reading.
      clamped: stale || !online ? undefined : s?.cmd,
      gamepad: this.gamepadWhy,
      hasRobot: !!id,
      estopBy: m?.summary?.estop?.by,
      me: this.who?.name,
      turnLimit: m?.info ? turnLimitAt(this.drive.asked.v !== 0 ? this.drive.asked.v : (s?.cmd.v ?? 0), m.info) : undefined,
    });
    this.renderMissionControl();
    if (m) {
      this.joints.update(m, now);
      if (m.info) this.joints.setLimits(m.info.limits.joint_max, this.turnLimitAngles(m));
      if (m.info && id) this.showGainsIfIdle(id, m.info.gains);
    }
    this.fleet.render([...this.models.values()], id, now);
  }

  private renderMissionControl(): void {
    const id = this.selected;
    renderMission(
      missionControl({
        canOperate: this.canOperate,
        robot: id,
        state: id && this.sessions ? missionOf(this.sessions, id) : undefined,
        name: missionNameInput().value,
        busy: this.missionBusy,
        kept: id ? this.keptMissions.get(id) : undefined,
      }),
      this.canOperate,
    );
  }

  /** The gains in force always; the inputs follow them unless the operator is editing. */
  private showGainsIfIdle(id: string, g: { kp: number; ki: number; kd: number }): void {
    const now = `Kp ${g.kp} · Ki ${g.ki} · Kd ${g.kd}`;
    if ($('gains-now').textContent !== now) $('gains-now').textContent = now;
    const form = $('gains');
    if (form.contains(document.activeElement) && document.activeElement?.tagName === 'INPUT') return;
    if ($('gains-msg').textContent === 'Sending…') return;
    this.showGains(id, g);
  }

  private debugHook() {
    return {
      drive: this.drive,
      latency: this.latency,
      models: this.models,
      path: this.path,
      selected: () => this.selected,
      needsArm: () => this.needsArm(),
      teleopOpen: () => !!this.teleop?.open,
      lastSent: () => this.teleop?.lastSent,
      framesSent: () => this.teleop?.framesSent ?? 0,
      sessions: () => this.sessions,
      recorderBanner: () => this.recorderAlert.showing,
    };
  }
}

const route = parseRoute(location.pathname);
const token = adoptToken(sessionTokenStore());
if (!token) askForToken();
else if (route.page === 'live') new App(token);
// The review page (/sessions, /sessions/{id}) is its own chunk, loaded only there.
else
  void import('./review/review')
    .then((m) => m.startReview(token))
    .catch((e: unknown) => reviewFailed(e));

/** The review page's chunk did not load (the server was updated under the page, the network
 * went): say so instead of leaving a blank page, and hide the live page's controls, which
 * nothing drives here (an E-STOP button that did nothing would be worse than none). */
function reviewFailed(e: unknown): void {
  document.getElementById('app')?.classList.add('hidden');
  const root = document.createElement('div');
  root.className = 'banners review-failed';
  document.body.prepend(root);
  const why = e instanceof Error ? e.message : String(e);
  new Banners(root).set('review', 'error', `Cannot load the review page: ${why}. Reload to try again.`, {
    label: 'Reload',
    run: () => location.reload(),
  });
  const live = document.createElement('a');
  live.className = 'navlink';
  live.href = '/';
  live.textContent = 'Live page';
  root.append(live);
}
