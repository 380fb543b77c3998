// The wire types of the MSMR public interface (docs/interface.md) that the page reads and
// writes. Unknown fields are ignored.

export type Mode = 'idle' | 'teleop' | 'api' | 'watchdog' | 'estop' | 'fault';
export type Role = 'viewer' | 'operator' | 'admin';

export interface Wheel {
  right: number;
  left: number;
}

export interface ModuleState {
  x: number;
  y: number;
  theta: number;
  v: number;
  omega: number;
  wheel: Wheel;
  wheel_cmd?: Wheel;
}

export interface PidTerms {
  p: number;
  i: number;
  d: number;
  output: number;
}

export interface JointState {
  angle: number;
  desired: number;
  error: number;
  terms?: PidTerms;
}

export interface LastCmd {
  seq?: number | null;
  source: string;
  sent_ns?: number | null;
  received_ns: number;
  applied_ns: number;
}

export interface RobotState {
  robot: string;
  seq: number;
  stamp_ns: number;
  mode: Mode;
  modules: ModuleState[];
  joints: JointState[];
  cmd: { v: number; omega: number };
  last_cmd?: LastCmd | null;
  /** True while the robot's own e-stop button is pressed (absent otherwise). */
  estop_input?: boolean;
}

export interface Geometry {
  d1: number;
  d2: number;
  w: number;
  r_w: number;
}

export interface Gains {
  kp: number;
  ki: number;
  kd: number;
}

export interface Limits {
  v_max: number;
  joint_max: number;
  watchdog_ms: number;
  curvature_max?: number;
  wheel_speed_max?: number;
}

export interface RobotInfo {
  robot: string;
  modules: number;
  geometry: Geometry;
  gains: Gains;
  limits: Limits;
  control_hz: number;
  state_hz: number;
  version: string;
}

export interface LeaseView {
  holder: string;
  source: string;
  expires_ns: number;
  /** An admin's override: it does not lapse (newer servers say so). */
  until_released?: boolean;
}

export interface RobotSummary {
  id: string;
  online: boolean;
  mode: Mode | null;
  lease: LeaseView | null;
  /** `epoch` advances with every e-stop of the robot the server learns of (absent from older
   * servers): a release naming it ends only that e-stop. */
  estop?: { latched: boolean; by: string | null; epoch?: number };
  /** Agent processes heard publishing its states in the last 2 s (0 for agents that attach no
   * instance id); more than one: two agents claim this id. Absent from older servers. */
  publishers?: number;
  /** What is wrong with the robot, in words (two agents claiming its id: the server refuses to
   * drive it and its telemetry mixes two robots), or null. Absent from older servers. */
  problem?: string | null;
}

export interface WhoAmI {
  name: string;
  role: Role;
}

export interface MarkAnswer {
  robot: string;
  stamp_ns: number;
  x: number;
  y: number;
  theta: number;
  note: string;
}

export interface DriveFrame {
  v: number;
  omega: number;
  seq: number;
  sent_ns: number;
}

/** Frames the teleop socket sends. */
export type TeleopServerFrame =
  | { type: 'lease'; robot: string; lease: LeaseView | null; you: boolean; change: string }
  | { type: 'error'; error: string; seq?: number | null }
  | { type: 'arm'; armed: boolean; why?: string };

/** The paper's Table 1, used until a robot's own RobotInfo arrives. */
export const DEFAULT_GEOMETRY: Geometry = { d1: 0.1303, d2: 0.1278, w: 0.2692, r_w: 0.0508 };

// --- post-mission review (issue 11): the session endpoints ---------------------------------

/** One session in `GET /api/sessions` (oldest first). */
export interface SessionInfo {
  id: string;
  robot: string;
  start_ns: number;
  /** null while recording. */
  end_ns: number | null;
  bytes: number;
  messages: number;
  /** The mission it records (`POST /api/robots/{id}/mission`), null outside one; absent on
   * servers without missions. */
  mission?: string | null;
  /** Its place in its chain of files (a mission, or a session split by size or time), from 1. */
  part?: number;
  /** The session this file continues (the previous part), null for the first. */
  previous?: string | null;
  /** True while a file cut off by a crash is rewritten into a finished one after the server's
   * start-up; absent on servers that recover before listing. */
  recovering?: boolean;
}

export interface JointSummary {
  max_rad: number;
  error_rms_rad: number;
  error_max_abs_rad: number;
}

/** `GET /api/sessions/{id}/summary`. */
export interface SessionStats {
  id: string;
  robot: string;
  finished: boolean;
  recording: boolean;
  messages: number;
  start_ns: number;
  end_ns: number | null;
  duration_s: number;
  states: number;
  states_undecoded: number;
  state_rate_hz: number;
  front_distance_m: number;
  front_displacement_m: number;
  mode_s: Record<string, number>;
  joint_max_rad: number;
  joint_error_rms_rad: number;
  joints: JointSummary[];
  /** Rear module's cross-track error against the front's path while moving; null when never moving. */
  rear_xtrack_max_m: number | null;
  rear_xtrack_mean_m: number | null;
  commands: Record<string, number>;
  events: Record<string, number>;
  /** Times the robot entered e-stop, fault, and was stopped by its watchdog (from its states). */
  estops: number;
  faults: number;
  watchdog_stops: number;
  marks: number;
}

/** `GET /api/sessions/{id}/track`: columns, every array as long as t_ns. */
export interface Track {
  robot: string;
  modules: number;
  joints: number;
  start_ns: number;
  end_ns: number | null;
  from_ns: number;
  to_ns: number;
  decimated: boolean;
  t_ns: number[];
  mode: (string | null)[];
  x: number[][];
  y: number[][];
  theta: number[][];
  joint_angle: number[][];
  joint_desired: number[][];
  joint_error: number[][];
  cmd_v: (number | null)[];
  cmd_omega: (number | null)[];
  asked_v: (number | null)[];
  asked_omega: (number | null)[];
  source: (string | null)[];
  /** Right wheel speed per module (the server names it `wheel_right`; `wheel` in the first
   * description of the endpoint): read through `wheelRight()`. */
  wheel_right?: (number | null)[][];
  wheel?: (number | null)[][];
  wheel_left: (number | null)[][];
  wheel_cmd_right: (number | null)[][];
  wheel_cmd_left: (number | null)[][];
}

/** One entry of `GET /api/sessions/{id}/events`. */
export interface SessionEvent {
  /** Log time, on the track's time axis. */
  t_ns: number;
  stamp_ns?: number;
  kind: string;
  detail: string;
  pose?: { x: number; y: number; theta: number };
}

export interface DownloadLink {
  url: string;
  expires_ns: number;
}

// --- missions and the recorder's health (docs/interface.md) ---------------------------------

/** `POST` / `DELETE /api/robots/{id}/mission`. */
export interface MissionAnswer {
  robot: string;
  /** The mission started or ended. */
  mission: string;
  /** The session file recording the robot now (null after ending the mission of a robot
   * that is offline). */
  session: string | null;
  /** The file just finished, if one was open. */
  closed: string | null;
  at_ns: number;
}

/** One robot whose recording fails. */
export interface RecordingFailure {
  robot: string;
  since_ns: number;
  error: string;
}

/** `recorder` in `GET /api/stats`. */
export interface RecorderStatus {
  /** `failing` while some robot's messages cannot be written (driving is not affected). */
  status: 'ok' | 'failing';
  /** One sentence for people: what is wrong and what to do, or that all is well. */
  line: string;
  failures: RecordingFailure[];
  recording: number;
  dropped: number;
  bad_payloads: number;
  write_errors: number;
}

/** `GET /api/stats` (the part the page reads). */
export interface ServerStats {
  sockets?: number;
  /** Absent on servers without the recorder's state. */
  recorder?: RecorderStatus;
}
