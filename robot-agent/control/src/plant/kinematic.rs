//! The kinematic chain plants: `kinematic` (wheel-steered followers that slide sideways, the
//! model the paper's controller assumes) and `trailer` (passive followers that roll).
//!
//! State: the front module's pose, every follower's heading, and every wheel's speed. Each
//! wheel follows its setpoint through a first-order lag (the motor controller's speed loop,
//! `tau` = 30 ms). The front moves as its wheels say (Eq. 5-7). A follower's heading turns at
//! the rate its own wheels set (Eq. 7, `Steered`) or at the rate a rolling trailer would
//! (`Passive`); its position follows from the rigid joint (corrected Eq. 2), so a steered
//! follower whose heading disagrees with the chain slides sideways, and the plant reports that
//! lateral slip speed. The joints' end stops are enforced: at a stop, the follower is dragged
//! round with its leader. Fixed-step RK4 at 1 ms for the pose, with the wheels' lag solved
//! exactly at the stage times (it is linear and held setpoints make it exact); setpoints are held
//! over a `step` call.
//!
//! Speed: with steered followers and no joint within a step's reach of its stop, every module
//! turns at a rate that depends on time alone, so RK4's stages are the step's start headings
//! times complex numbers the rates set, and the step is applied in that closed form (the same
//! RK4 step, its sums regrouped); near a stop, and for passive followers, the stages are
//! evaluated one by one.

use crate::kinematics::{Twist, WheelPair, forward};
use crate::params::{Geometry, Params};
use crate::plant::{Drive, DriveError, Reading, Truth, check_setpoints};
use nalgebra::{Isometry2, Translation2, UnitComplex, Vector2};

/// How the followers' headings evolve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Followers {
    /// By their own wheels (Eq. 7); they slide sideways when that disagrees with the chain.
    Steered,
    /// As rolling trailers; their wheels do nothing.
    Passive,
}

/// Default integration step, s.
pub const STEP_S: f64 = 1e-3;

/// How far below the stop's sine a joint's counts as at the stop. A joint projected onto its
/// stop has a sine that rounds to either side of the stop's; without this allowance, whether
/// the follower then reads as dragged round (its turn rate and slip) would be left to rounding.
const STOP_ROUNDING: f64 = 1e-12;

/// The continuous state: front position, every module's heading as a unit vector
/// `e = (cos theta, sin theta)`, wheel speeds. Headings as vectors make the derivative free of
/// trigonometry (`de/dt = omega n`), which is most of the plant's speed; they are renormalised
/// after every step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct State<const N: usize> {
    position_m: Vector2<f64>,
    heading: [Vector2<f64>; N],
}

impl<const N: usize> State<N> {
    fn axpy(&self, h: f64, d: &Self) -> Self {
        let mut s = *self;
        s.position_m += h * d.position_m;
        for k in 0..N {
            s.heading[k] += h * d.heading[k];
        }
        s
    }
}

/// A kinematic plant for `params.modules` modules (2..=8), sized at compile time so the hot
/// loop carries no unused modules; `step_s` overrides the RK4 step.
pub fn boxed(
    params: &Params,
    followers: Followers,
    speed_m_s: f64,
    step_s: Option<f64>,
) -> Box<dyn Drive> {
    boxed_at(params, followers, speed_m_s, step_s, None)
}

/// Where a chain starts: the front module's centre (m, world frame) and every module's heading
/// (rad, front first; missing ones take the heading before them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement<'a> {
    /// The front module's centre, m.
    pub front_m: (f64, f64),
    /// Every module's heading, rad.
    pub headings_rad: &'a [f64],
}

/// [`boxed`], with the chain placed as `placement` says instead of straight at the origin
/// (every module rolling at `speed_m_s` along its own heading).
pub fn boxed_at(
    params: &Params,
    followers: Followers,
    speed_m_s: f64,
    step_s: Option<f64>,
    placement: Option<Placement<'_>>,
) -> Box<dyn Drive> {
    fn make<const N: usize>(
        p: &Params,
        f: Followers,
        v: f64,
        step: Option<f64>,
        at: Option<Placement<'_>>,
    ) -> Box<dyn Drive> {
        let mut plant = KinematicPlant::<N>::new(p, f, v);
        if let Some(at) = at {
            plant.place(at);
        }
        Box::new(match step {
            Some(h) => plant.with_step(h),
            None => plant,
        })
    }
    let (p, f, v, h, at) = (params, followers, speed_m_s, step_s, placement);
    match params.modules {
        0..=2 => make::<2>(p, f, v, h, at),
        3 => make::<3>(p, f, v, h, at),
        4 => make::<4>(p, f, v, h, at),
        5 => make::<5>(p, f, v, h, at),
        6 => make::<6>(p, f, v, h, at),
        7 => make::<7>(p, f, v, h, at),
        _ => make::<8>(p, f, v, h, at),
    }
}

/// The wheel lag's decay over half a step and a whole step `h`.
fn decays(h: f64, tau_s: f64) -> (f64, f64) {
    ((-h / (2.0 * tau_s)).exp(), (-h / tau_s).exp())
}

/// A quantity's values at a step's start, midpoint (RK4's stages 2 and 3) and end.
type Stages = (f64, f64, f64);

/// RK4 over one step of a module that turns at a rate set by time alone, `de/dt = omega(t) i e`
/// (headings as complex numbers, `i e` the left vector), whose rate is `x1`, `xm` and `xe` times
/// `1/h` at the step's start, midpoint (stages 2 and 3) and end. The equation is linear in `e`,
/// so the stages are `z_s e` with `z1 = 1`, `z2 = 1 + i x1/2`, `z3 = 1 + i (xm/2) z2`,
/// `z4 = 1 + i xm z3`, and the step `e + h/6 (k1 + 2 k2 + 2 k3 + k4)` is `e + d e` with `d` as
/// returned: `i/6 (x1 + 2 xm (z2 + z3) + xe z4)`, multiplied out.
fn heading_step((x1, xm, xe): Stages) -> (f64, f64) {
    // re = (s + 4 xm) / 6 - xm^2 s / 12, im = xm (s + xm - x1 xm xe / 4) / 6, with s = x1 + xe.
    let s = x1 + xe;
    let re = s * (1.0 / 6.0 - xm * xm * (1.0 / 12.0)) + xm * (2.0 / 3.0);
    let im = xm * (1.0 / 6.0) * (s + xm - 0.25 * (x1 * xe) * xm);
    (-im, re)
}

/// RK4's position step for a module moving at `u/h` along its heading, `u1`, `um`, `ue` at the
/// step's start, midpoint and end, while its heading turns as in [`heading_step`] (`turn`): the
/// stages' velocities are `u_s z_s e / h`, so the step is `p + c e` with `c` as returned:
/// `(u1 + 2 um (z2 + z3) + ue z4) / 6`, multiplied out.
fn position_step(turn: Stages, (u1, um, ue): Stages) -> (f64, f64) {
    // re = (u1 + 4 um + ue) / 6 - xm (um x1 + ue xm) / 12,
    // im = (um (x1 + xm) + ue xm (1 - x1 xm / 4)) / 6.
    let (x1, xm, _) = turn;
    let re = (u1 + ue) * (1.0 / 6.0) + um * (2.0 / 3.0) - xm * (1.0 / 12.0) * (um * x1 + ue * xm);
    let im = (um * (x1 + xm) + ue * xm * (1.0 - 0.25 * (x1 * xm))) * (1.0 / 6.0);
    (re, im)
}

/// The complex product `(re + i im) e`.
fn times(c: (f64, f64), e: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(c.0 * e.x - c.1 * e.y, c.0 * e.y + c.1 * e.x)
}

/// What a run of closed-form steps ([`KinematicPlant::rk4_turning`]) carries from step to step,
/// scaled to one full step `h`: each module's turn `h omega` and the front's travel `h v` are the
/// setpoints' plus a deviation that decays with the wheels' lag.
#[derive(Debug, Clone, Copy)]
struct Turning<const N: usize> {
    /// `h omega` at each module's setpoint, rad.
    turn_setpoint: [f64; N],
    /// `h omega` now, less the setpoint's.
    turn_lag: [f64; N],
    /// `h v` at the front's setpoint, m.
    travel_setpoint: f64,
    /// `h v` of the front now, less the setpoint's.
    travel_lag: f64,
    /// The wheels' decay towards their setpoints since they were last brought up to date.
    wheel_decay: f64,
    /// The bound on each joint's `|sin|` that keeps it clear of its stop over a step
    /// ([`KinematicPlant::clear_sin`]; entry `k` for the joint ahead of module `k`).
    clear_sin: [f64; N],
}

impl<const N: usize> Turning<N> {
    /// The turns and travel over the next full step, each at the step's start, midpoint and
    /// end, given the lag's decays over half and all of a step; moves the deviations to the
    /// step's end.
    fn stages(&mut self, half: f64, full: f64) -> ([Stages; N], Stages) {
        let at = |setpoint: f64, lag: f64| {
            (setpoint + lag, setpoint + lag * half, setpoint + lag * full)
        };
        let mut turns: [Stages; N] = [(0.0, 0.0, 0.0); N];
        for (t, (sp, lag)) in turns
            .iter_mut()
            .zip(self.turn_setpoint.iter().zip(&mut self.turn_lag))
        {
            *t = at(*sp, *lag);
            *lag *= full;
        }
        let travel = at(self.travel_setpoint, self.travel_lag);
        self.travel_lag *= full;
        self.wheel_decay *= full;
        (turns, travel)
    }
}

/// The left unit vector of a heading vector.
fn left_of(e: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-e.y, e.x)
}

/// `(cos phi, sin phi)` of the joint angle `phi = theta_leader - theta_follower`.
fn joint_cos_sin(leader: &Vector2<f64>, follower: &Vector2<f64>) -> (f64, f64) {
    (
        leader.dot(follower),
        follower.x * leader.y - follower.y * leader.x,
    )
}

/// The kinematic plants (see the module docs).
#[derive(Debug, Clone)]
pub struct KinematicPlant<const N: usize> {
    followers: Followers,
    geometry: Geometry,
    /// The speed loop's time constant, s.
    tau_s: f64,
    /// `exp(-h / (2 tau))` and `exp(-h / tau)` for the RK4 step `h`: the wheels' first-order lag
    /// is solved exactly at the stage times, so only the pose goes through RK4.
    decay_half_full: (f64, f64),
    /// Wheel speeds, rad/s.
    wheel_rad_s: [WheelPair; N],
    /// `r_w / 2`, m.
    half_radius_m: f64,
    /// `r_w / w`.
    radius_over_width: f64,
    /// `1 / d2`, 1/m.
    inv_d2_per_m: f64,
    joint_max_rad: f64,
    sin_joint_max: f64,
    /// The sine of the joint angle from which the end stop drags a follower: the stop's, less
    /// [`STOP_ROUNDING`].
    sin_stop: f64,
    step_s: f64,
    state: State<N>,
    setpoints: [WheelPair; N],
    time_s: f64,
    reading: Reading,
    truth: Truth,
}

/// Turn rates and world velocities of every module, alongside a derivative.
type Rates<const N: usize> = ([f64; N], [Vector2<f64>; N]);

impl<const N: usize> KinematicPlant<N> {
    /// A chain of `N` modules (whatever `params.modules` says: [`boxed`] picks `N` from it)
    /// straight along +x with the front centre at the origin, rolling at `speed_m_s`.
    pub fn new(params: &Params, followers: Followers, speed_m_s: f64) -> Self {
        let w0 = speed_m_s / params.geometry.wheel_radius_m;
        let wheels = WheelPair {
            right: w0,
            left: w0,
        };
        let mut plant = Self {
            followers,
            geometry: params.geometry,
            tau_s: params.motor.speed_loop_time_constant_s,
            decay_half_full: decays(STEP_S, params.motor.speed_loop_time_constant_s),
            wheel_rad_s: [wheels; N],
            half_radius_m: params.geometry.wheel_radius_m / 2.0,
            radius_over_width: params.geometry.wheel_radius_m / params.geometry.width_m,
            inv_d2_per_m: 1.0 / params.geometry.d2_m,
            joint_max_rad: params.limits.joint_max_rad,
            sin_joint_max: params.limits.joint_max_rad.sin(),
            sin_stop: params.limits.joint_max_rad.sin() - STOP_ROUNDING,
            step_s: STEP_S,
            state: State {
                position_m: Vector2::zeros(),
                heading: [Vector2::x(); N],
            },
            setpoints: [wheels; N],
            time_s: 0.0,
            reading: Reading::zeroed(N),
            truth: Truth::zeroed(N),
        };
        plant.observe();
        plant
    }

    /// Puts the chain where `at` says (non-finite values are ignored: the module keeps the
    /// heading before it).
    fn place(&mut self, at: Placement<'_>) {
        let (x, y) = at.front_m;
        if x.is_finite() && y.is_finite() {
            self.state.position_m = Vector2::new(x, y);
        }
        let mut previous = Vector2::x();
        for k in 0..N {
            let heading = at
                .headings_rad
                .get(k)
                .copied()
                .filter(|t| t.is_finite())
                .map_or(previous, |t| Vector2::new(t.cos(), t.sin()));
            self.state.heading[k] = heading;
            previous = heading;
        }
        self.observe();
    }

    /// The same plant integrated with RK4 steps of `step_s` (positive; others keep the default).
    pub fn with_step(mut self, step_s: f64) -> Self {
        if step_s.is_finite() && step_s > 0.0 {
            self.step_s = step_s;
            self.decay_half_full = decays(step_s, self.tau_s);
        }
        self
    }

    /// Time derivative of the state, with each module's turn rate and world velocity.
    /// `all_velocities`: also the followers' world velocities (the trailer model and the
    /// outputs need them; the steered model's RK4 stages do not).
    fn derivative(
        &self,
        s: &State<N>,
        wheels: &[WheelPair; N],
        all_velocities: bool,
    ) -> (State<N>, Rates<N>) {
        let g = &self.geometry;
        let mut d = State {
            position_m: Vector2::zeros(),
            heading: [Vector2::zeros(); N],
        };
        let mut rate = [0.0; N];
        let mut vel = [Vector2::zeros(); N];
        // Eq. 6 and 7 with the constants folded.
        let w0 = wheels[0];
        vel[0] = (self.half_radius_m * (w0.right + w0.left)) * s.heading[0];
        rate[0] = self.radius_over_width * (w0.right - w0.left);
        for k in 1..N {
            let (cos_j, sin_j) = joint_cos_sin(&s.heading[k - 1], &s.heading[k]);
            let mut r = match self.followers {
                Followers::Steered => self.radius_over_width * (wheels[k].right - wheels[k].left),
                Followers::Passive => {
                    // Trailer kinematics: (v_l sin(phi) - d1 w_l cos(phi)) / d2.
                    let v_leader = vel[k - 1].dot(&s.heading[k - 1]);
                    (v_leader * sin_j - g.d1_m * rate[k - 1] * cos_j) * self.inv_d2_per_m
                }
            };
            // End stop: the joint may not open further, so the follower turns with its leader.
            let opening = rate[k - 1] - r;
            if (sin_j >= self.sin_stop && opening > 0.0)
                || (sin_j <= -self.sin_stop && opening < 0.0)
            {
                r = rate[k - 1];
            }
            rate[k] = r;
            if !all_velocities {
                continue;
            }
            // Corrected Eq. 3: v_f = v_l - d1 w_l n_l - d2 w_f n_f.
            vel[k] = vel[k - 1]
                - g.d1_m * rate[k - 1] * left_of(&s.heading[k - 1])
                - g.d2_m * r * left_of(&s.heading[k]);
        }
        d.position_m = vel[0];
        for ((dh, h), r) in d.heading.iter_mut().zip(&s.heading).zip(&rate) {
            *dh = *r * left_of(h);
        }
        (d, (rate, vel))
    }

    /// The wheel lag's decays over half and all of a step `h`.
    fn decays_over(&self, h: f64) -> (f64, f64) {
        if h == self.step_s {
            self.decay_half_full
        } else {
            decays(h, self.tau_s)
        }
    }

    /// The closed-form steps' carry for the present wheels and setpoints.
    fn turning(&self) -> Turning<N> {
        let h = self.step_s;
        let turn = |w: &WheelPair| h * self.radius_over_width * (w.right - w.left);
        let travel = |w: &WheelPair| h * self.half_radius_m * (w.right + w.left);
        let turn_setpoint = self.setpoints.each_ref().map(turn);
        let mut turn_lag = self.wheel_rad_s.each_ref().map(turn);
        for (lag, sp) in turn_lag.iter_mut().zip(&turn_setpoint) {
            *lag -= sp;
        }
        let travel_setpoint = travel(&self.setpoints[0]);
        Turning {
            turn_setpoint,
            turn_lag,
            travel_setpoint,
            travel_lag: travel(&self.wheel_rad_s[0]) - travel_setpoint,
            wheel_decay: 1.0,
            clear_sin: self.clear_sin(&turn_setpoint, &turn_lag),
        }
    }

    /// For the joint ahead of each module `k >= 1` (entry `k`; entry 0 is unused), how large
    /// `|sin|` of its angle may be at the start of a step for no RK4 stage of that step, nor its
    /// result, to reach the stop, while each module turns by at most `x = h |omega|` per step,
    /// the larger of now's and its setpoint's (the lag moves each rate monotonically from one
    /// to the other). A stage heading is `z_s e` with `|z_s - 1| <= x (1 + x)` for `x` up to
    /// 0.1 ([`heading_step`]; the step's result obeys the same bound), so with headings of unit
    /// length a stage's joint sine is within `eps_l + eps_f + eps_l eps_f` of the start's, for
    /// `eps = x (1 + x)` of the leader and of the follower; a margin covers rounding.
    fn clear_sin(&self, turn_setpoint: &[f64; N], turn_lag: &[f64; N]) -> [f64; N] {
        let reach: [f64; N] = std::array::from_fn(|k| {
            let x = (turn_setpoint[k] + turn_lag[k])
                .abs()
                .max(turn_setpoint[k].abs());
            if x <= 0.1 {
                x * (1.0 + x)
            } else {
                f64::INFINITY
            }
        });
        let mut bound = [f64::NEG_INFINITY; N];
        for (b, pair) in bound[1..].iter_mut().zip(reach.windows(2)) {
            let (lead, follow) = (pair[0], pair[1]);
            *b = self.sin_stop - (1.01 * (lead + follow + lead * follow) + 1e-9);
        }
        bound
    }

    /// Whether every joint's `|sin|` is below its bound in `t`.
    fn clear_of_stops(&self, t: &Turning<N>) -> bool {
        let e = &self.state.heading;
        (1..N).all(|k| joint_cos_sin(&e[k - 1], &e[k]).1.abs() < t.clear_sin[k])
    }

    /// Applies the wheels' decay accumulated in `t` (the wheels' exact lag, taken at once over
    /// a run of closed-form steps).
    fn settle_wheels(&mut self, t: &mut Turning<N>) {
        for (w, sp) in self.wheel_rad_s.iter_mut().zip(&self.setpoints) {
            w.right = sp.right + (w.right - sp.right) * t.wheel_decay;
            w.left = sp.left + (w.left - sp.left) * t.wheel_decay;
        }
        t.wheel_decay = 1.0;
    }

    /// One full RK4 step for steered followers none of whose joints can reach its stop within it
    /// ([`Self::clear_of_stops`]): every rate then depends on time alone, and the step follows
    /// from [`heading_step`] and [`position_step`] with no derivative evaluated.
    fn rk4_turning(&mut self, t: &mut Turning<N>) {
        let (half, full) = self.decay_half_full;
        let (turns, travel) = t.stages(half, full);
        let e0 = self.state.heading[0];
        self.state.position_m += times(position_step(turns[0], travel), &e0);
        for (e, turn) in self.state.heading.iter_mut().zip(turns) {
            *e += times(heading_step(turn), e);
        }
        self.time_s += self.step_s;
    }

    fn rk4(&mut self, h: f64) {
        let (half, full) = self.decays_over(h);
        let lag = |decay: f64| {
            let mut w = self.wheel_rad_s;
            for (w, sp) in w.iter_mut().zip(&self.setpoints) {
                w.right = sp.right + (w.right - sp.right) * decay;
                w.left = sp.left + (w.left - sp.left) * decay;
            }
            w
        };
        let (w_mid, w_end) = (lag(half), lag(full));
        let s = self.state;
        let vel = self.followers == Followers::Passive;
        let (k1, _) = self.derivative(&s, &self.wheel_rad_s, vel);
        let (k2, _) = self.derivative(&s.axpy(h / 2.0, &k1), &w_mid, vel);
        let (k3, _) = self.derivative(&s.axpy(h / 2.0, &k2), &w_mid, vel);
        let (k4, _) = self.derivative(&s.axpy(h, &k3), &w_end, vel);
        self.wheel_rad_s = w_end;
        let mut next = s
            .axpy(h / 6.0, &k1)
            .axpy(h / 3.0, &k2)
            .axpy(h / 3.0, &k3)
            .axpy(h / 6.0, &k4);
        // Project each joint back into its range (RK4 stages may step past a stop).
        for k in 1..N {
            let (_, sin_j) = joint_cos_sin(&next.heading[k - 1], &next.heading[k]);
            if sin_j.abs() > self.sin_joint_max {
                let lead = next.heading[k - 1].y.atan2(next.heading[k - 1].x);
                let clamped = self.joint_max_rad.copysign(sin_j);
                next.heading[k] = forward(lead - clamped);
            }
        }
        self.state = next;
        self.time_s += h;
    }

    /// Fills the reading and the truth from the state (headings of unit length).
    #[allow(clippy::needless_range_loop)] // k indexes poses, velocities, wheels and joints alike
    fn observe(&mut self) {
        let g = self.geometry;
        let s = self.state;
        let (_, (rate, vel)) = self.derivative(&s, &self.wheel_rad_s, true);
        let truth = &mut self.truth;
        let reading = &mut self.reading;
        truth.time_s = self.time_s;
        let poses = &mut truth.poses[..N];
        let twists = &mut truth.twists[..N];
        let slip = &mut truth.lateral_slip_m_s[..N];
        let at_stop = &mut truth.joint_at_stop[..N - 1];
        let joints = &mut reading.joint_rad[..N - 1];
        let wheels = &mut reading.wheel_rad_s[..N];
        let yaw_rates = &mut reading.yaw_rate_rad_s[..N];
        let mut centre = s.position_m;
        for k in 0..N {
            let e = s.heading[k];
            if k > 0 {
                // Corrected Eq. 2: p_f = p_l - d1 e_l - d2 e_f.
                centre = centre - g.d1_m * s.heading[k - 1] - g.d2_m * e;
                let (cos_j, sin_j) = joint_cos_sin(&s.heading[k - 1], &e);
                let joint = sin_j.atan2(cos_j);
                joints[k - 1] = joint;
                at_stop[k - 1] = joint.abs() >= self.joint_max_rad - 1e-9;
            }
            poses[k] = Isometry2::from_parts(
                Translation2::from(centre),
                UnitComplex::from_cos_sin_unchecked(e.x, e.y),
            );
            twists[k] = Twist::new(vel[k].dot(&e), rate[k]);
            slip[k] = vel[k].dot(&left_of(&e));
            wheels[k] = self.wheel_rad_s[k];
            yaw_rates[k] = rate[k];
        }
    }
}

impl<const N: usize> Drive for KinematicPlant<N> {
    fn modules(&self) -> usize {
        N
    }

    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError> {
        self.advance(setpoints, dt_s, true)
    }

    fn reading(&self) -> &Reading {
        &self.reading
    }

    fn truth(&self) -> Option<&Truth> {
        Some(&self.truth)
    }
}

impl<const N: usize> KinematicPlant<N> {
    /// [`Drive::step`]; `closed_form`: take [`Self::rk4_turning`] where it applies (always, but
    /// for the tests that compare it with the stage-by-stage steps).
    fn advance(
        &mut self,
        setpoints: &[WheelPair],
        dt_s: f64,
        closed_form: bool,
    ) -> Result<(), DriveError> {
        check_setpoints(setpoints, N)?;
        self.setpoints[..N].copy_from_slice(setpoints);
        let mut turning =
            (closed_form && self.followers == Followers::Steered).then(|| self.turning());
        let mut remaining = dt_s;
        while remaining > 1e-12 {
            // `remaining.min(self.step_s)`, for a `remaining` that cannot be NaN here.
            let h = if remaining < self.step_s {
                remaining
            } else {
                self.step_s
            };
            match &mut turning {
                Some(t) if h == self.step_s && self.clear_of_stops(t) => self.rk4_turning(t),
                Some(t) => {
                    self.settle_wheels(t);
                    self.rk4(h);
                    *t = self.turning();
                }
                None => self.rk4(h),
            }
            remaining -= h;
        }
        if let Some(t) = &mut turning {
            self.settle_wheels(t);
        }
        // RK4 keeps the headings' length to O(h^5) per step: renormalising once per call is
        // enough, and saves a square root per module per step.
        for e in &mut self.state.heading {
            *e = e.normalize();
        }
        self.observe();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{follower_pose, wheels_from_twist};

    fn run(plant: &mut KinematicPlant<2>, setpoints: &[WheelPair], seconds: f64) {
        for _ in 0..(seconds / 0.01).round() as usize {
            plant.step(setpoints, 0.01).expect("valid setpoints");
        }
    }

    #[test]
    fn steady_front_radius_is_v_over_omega() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Passive, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.2), &p.geometry);
        run(&mut plant, &[front, front], 5.0);
        // After the lag has settled the front turns at exactly 0.2 rad/s at 0.1 m/s: R = 0.5 m.
        let t = plant.truth().expect("simulated").twists[0];
        assert!((t.v_m_s / t.omega_rad_s - 0.5).abs() < 1e-9);
    }

    #[test]
    fn trailer_settles_at_the_exact_angle_without_slip() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Passive, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.1), &p.geometry);
        run(&mut plant, &[front, front], 60.0);
        let exact = crate::desired::exact_rad(1.0, &p.geometry);
        assert!(
            (plant.reading().joint_rad[0] - exact).abs() < 1e-6,
            "{}",
            plant.reading().joint_rad[0]
        );
        assert!(plant.truth().expect("simulated").lateral_slip_m_s[1].abs() < 1e-9);
    }

    #[test]
    fn steered_follower_that_disagrees_slides_and_the_joint_holds() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Steered, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.0), &p.geometry);
        let rear = wheels_from_twist(Twist::new(0.1, 1.0), &p.geometry);
        run(&mut plant, &[front, rear], 0.3);
        let truth = plant.truth().expect("simulated");
        assert!(
            truth.lateral_slip_m_s[1].abs() > 0.01,
            "{}",
            truth.lateral_slip_m_s[1]
        );
        // The joint constraint holds exactly: the rear pose is the chain's.
        let expected = follower_pose(
            &truth.poses[0],
            truth.poses[1].rotation.angle(),
            &p.geometry,
        );
        assert!((expected.translation.vector - truth.poses[1].translation.vector).norm() < 1e-12);
        // Driven on, the joint reaches its stop and stays there.
        run(&mut plant, &[front, rear], 5.0);
        assert!((plant.reading().joint_rad[0] + p.limits.joint_max_rad).abs() < 1e-9);
        assert!(plant.truth().expect("simulated").joint_at_stop[0]);
    }

    #[test]
    fn a_follower_dragged_along_its_stop_turns_with_its_leader() {
        // The front turns left while the rear steers right: the joint opens onto its stop and the
        // rear is dragged round. Projected onto the stop, the joint's sine rounds to either side
        // of the stop's; on every tick the rear must read as turning with the front.
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Steered, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.3), &p.geometry);
        let rear = wheels_from_twist(Twist::new(0.1, -0.5), &p.geometry);
        run(&mut plant, &[front, rear], 2.0);
        for _ in 0..400 {
            plant.step(&[front, rear], 0.01).expect("valid setpoints");
            let (reading, truth) = (plant.reading(), plant.truth().expect("simulated"));
            assert!(truth.joint_at_stop[0], "{}", reading.joint_rad[0]);
            assert_eq!(reading.yaw_rate_rad_s[1], reading.yaw_rate_rad_s[0]);
            assert_eq!(truth.twists[1].omega_rad_s, truth.twists[0].omega_rad_s);
        }
    }

    #[test]
    fn a_closed_form_step_is_the_stage_by_stage_step() {
        // A three-module chain mid-turn, its wheels lagging new setpoints, joints clear of stops.
        let p = Params {
            modules: 3,
            ..Params::default()
        };
        let mut plant = KinematicPlant::<3>::new(&p, Followers::Steered, 0.1);
        let twist = |v, omega| wheels_from_twist(Twist::new(v, omega), &p.geometry);
        plant
            .advance(
                &[twist(0.1, 0.4), twist(0.1, 0.1), twist(0.1, -0.2)],
                1.0,
                false,
            )
            .expect("valid setpoints");
        plant.setpoints = [twist(0.2, -0.3), twist(0.15, 0.5), twist(0.05, 0.8)];
        let mut staged = plant.clone();
        let mut t = plant.turning();
        assert!(plant.clear_of_stops(&t));
        for _ in 0..10 {
            plant.rk4_turning(&mut t);
            staged.rk4(STEP_S);
        }
        plant.settle_wheels(&mut t);
        let (a, b) = (plant.state, staged.state);
        assert!((a.position_m - b.position_m).norm() < 1e-15);
        for (ea, eb) in a.heading.iter().zip(&b.heading) {
            assert!((ea - eb).norm() < 1e-15, "{ea} vs {eb}");
        }
        for (wa, wb) in plant.wheel_rad_s.iter().zip(&staged.wheel_rad_s) {
            assert!((wa.right - wb.right).abs() < 1e-13 && (wa.left - wb.left).abs() < 1e-13);
        }
        assert_eq!(plant.time_s, staged.time_s);
    }

    /// Runs two chains side by side, one with the closed-form steps where they apply and one
    /// stage by stage, through turns, disagreeing followers, stops and odd call lengths, and
    /// returns the largest difference in any pose, joint, twist, slip or wheel speed.
    fn closed_form_gap<const N: usize>(followers: Followers) -> f64 {
        let p = Params {
            modules: N,
            ..Params::default()
        };
        let mut fast = KinematicPlant::<N>::new(&p, followers, 0.1);
        let mut staged = fast.clone();
        let mut gap: f64 = 0.0;
        for tick in 0..3000 {
            let t = tick as f64 * 0.01;
            let dt = if tick % 7 == 3 { 0.0125 } else { 0.01 };
            let mut setpoints = [WheelPair::default(); N];
            for (k, sp) in setpoints.iter_mut().enumerate() {
                // The front weaves; followers steer their own way, hard enough to reach the stops.
                let omega = 0.6 * (0.3 * t).sin() + 0.8 * k as f64 * (0.17 * t + k as f64).cos();
                *sp =
                    wheels_from_twist(Twist::new(0.1 + 0.05 * (0.1 * t).sin(), omega), &p.geometry);
            }
            fast.advance(&setpoints, dt, true).expect("valid setpoints");
            staged
                .advance(&setpoints, dt, false)
                .expect("valid setpoints");
            let (a, b) = (fast.truth().expect("sim"), staged.truth().expect("sim"));
            for k in 0..N {
                let (pa, pb) = (a.poses[k], b.poses[k]);
                gap = gap
                    .max((pa.translation.vector - pb.translation.vector).norm())
                    .max(pa.rotation.angle_to(&pb.rotation).abs())
                    .max((a.twists[k].v_m_s - b.twists[k].v_m_s).abs())
                    .max((a.twists[k].omega_rad_s - b.twists[k].omega_rad_s).abs())
                    .max((a.lateral_slip_m_s[k] - b.lateral_slip_m_s[k]).abs());
                let (wa, wb) = (
                    fast.reading().wheel_rad_s[k],
                    staged.reading().wheel_rad_s[k],
                );
                gap = gap
                    .max((wa.right - wb.right).abs())
                    .max((wa.left - wb.left).abs());
            }
            for (ja, jb) in fast
                .reading()
                .joint_rad
                .iter()
                .zip(&staged.reading().joint_rad)
            {
                gap = gap.max((ja - jb).abs());
            }
            assert_eq!(a.joint_at_stop, b.joint_at_stop, "at {t} s");
        }
        gap
    }

    #[test]
    fn closed_form_steps_are_the_stage_by_stage_steps() {
        // The same RK4 steps with their sums regrouped: they agree to rounding.
        for gap in [
            closed_form_gap::<2>(Followers::Steered),
            closed_form_gap::<5>(Followers::Steered),
            closed_form_gap::<2>(Followers::Passive),
        ] {
            assert!(gap < 1e-10, "{gap}");
        }
    }

    #[test]
    fn bad_setpoints_are_refused() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Steered, 0.0);
        assert!(plant.step(&[WheelPair::default()], 0.01).is_err());
        let nan = WheelPair {
            right: f64::NAN,
            left: 0.0,
        };
        assert!(plant.step(&[nan, nan], 0.01).is_err());
    }
}
