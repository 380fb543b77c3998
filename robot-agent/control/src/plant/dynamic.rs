//! Dynamic plant: rigid-body chain, friction-limited contact, slipping wheels, DC motors.
//!
//! # Model
//! *Chain.* `N` modules in minimal coordinates `q = (x_0, y_0, theta_0, ..., theta_{N-1})`,
//! module 0 at the front, so the yaw joints hold exactly by construction: module `k`'s centre is
//! `p_k = p_0 - sum_{i<k} (d1 e_i + d2 e_{i+1})` (corrected Eq. 2, `docs/paper.md`) and joint
//! `i`'s angle is `phi_i = theta_i - theta_{i+1}`. Each module has mass `m`; yaw inertia `I_1`
//! for the front and `I_2` for the others (Table 1). Virtual work over the centre Jacobians
//! `J_k` (`p_k' = J_k q'`, corrected Eq. 3) gives `M(q) q'' + bias(q, q') = Q + G^T lambda`,
//! with `M = sum_k (m J_k^T J_k + I_k e_theta_k e_theta_k^T)` and the centripetal
//! `bias = sum_k m J_k^T a_k`, `a_k = sum_j c_kj theta_j'^2 e_j` (corrected Eq. 4); see
//! [`chain`]. The paper's appendix model is not used (`docs/paper.md`, Errata: garbled, `N J`
//! where a gearbox reflects `N^2 J`).
//!
//! *Lateral contact.* The magnetic wheels stop a module's centre from moving sideways,
//! `n_k . p_k' = 0`, as long as the force this takes stays within the friction limit
//! `mu N_mag` (`contact.lateral_friction_limit_n`, 90 N); beyond it the module slides and
//! Coulomb friction of the limit opposes its sideways velocity until that velocity vanishes or
//! reverses (stick-slip, [`contact`]).
//!
//! *Wheels.* Each wheel has its own speed `omega_w`. Its contact point, `w/2` to the right
//! (`-n_k`) or left of the centre, moves forward at `v_k + omega_k w/2` (right) or `v_k - omega_k
//! w/2` (left), consistent with Eq. 7; in `q` that is a row `W = e_k^T J_k +/- (w/2)
//! e_theta_k^T`. The slip `s = r_w omega_w - W q'` sets the traction `F = F_max tanh(c s / F_max)`
//! ([`traction`]), which pushes the module along `e_k` at the contact point (generalised force
//! `W^T F`: a right-wheel force turns the module counter-clockwise by `F w/2`) and brakes the
//! wheel: `J_eff omega_w' = N K_T i - b omega_w - r_w F`, with `J_eff = N^2 J` and `b` on the
//! wheel side of the gearbox (`docs/paper.md`, Errata: Table 1's motor values). The hull offers
//! no rolling resistance, so a free robot's top speed is the no-load wheel speed times `r_w`.
//!
//! *Motors.* `L i' = V - R i - K_V N omega_w` ([`motor`]); `V` comes from the motor
//! controller's own PI speed loop on each wheel, saturated at the supply `+/-V_s` with
//! anti-windup and tuned by pole cancellation for a first-order closed loop with
//! `motor.speed_loop_time_constant_s` ([`speed_loop`]: `Ti = J_eff R / (N^2 K_T K_V + R b)` =
//! 51.9 ms, `Kp = Ti / (G tau_c)` = 4.61 V s/rad). The H-bridge is lossless: the battery
//! delivers `sum V i` (negative while regenerating).
//!
//! *End stops.* Each joint stays within `+/- limits.joint_max_rad`: a one-sided constraint on
//! the joint rate, active only when the joint would otherwise pass its stop; it removes the rate
//! into the stop (a plastic impact) and can only push.
//!
//! # Scheme ([`integrator`])
//! Fixed internal step `h` (default [`DEFAULT_STEP_S`]; `step(dt)` splits `dt` into equal steps
//! no longer than it), semi-implicit Euler. The system is stiff (winding `L / R` = 0.12 ms; a
//! module's slip mode `m / (2 c)` = 0.28 ms, its yaw slip mode `I / (2 c (w/2)^2)` = 0.15 ms), so
//! every fast coupling is implicit in the new velocities, where all of them are linear:
//! 1. The speed loops sample the wheel speeds and set the voltages held over the step.
//! 2. Traction is linearised with its secant slope `sigma = F(s)/s` at the current slip,
//!    `F_new = sigma (r_w omega_new - W u_new)`. Like the tangent `dF/ds` it equals the law at
//!    the current state, but as a line through the origin it cannot overshoot the 1 cm/s linear
//!    band of the law in one step (the tangent makes a Newton step on `tanh` there, which
//!    diverges once a wheel saturates) and it cannot add energy. Where a wheel breaks loose or
//!    grips again within the step, the step is re-solved with the secant at the new slip
//!    (a Picard iteration towards fully implicit traction, at most 4 solves).
//! 3. The winding is implicit Euler, `i_new = a i + b_v V - g omega_new`, linear in the new wheel
//!    speed; each wheel's equation is then scalar in `omega_new` given `u_new` and is eliminated,
//!    leaving one symmetric positive definite system `A u_new = b + G^T lambda` of size `N + 2`.
//! 4. The contact rows `G` (sideways velocity of each centre, rate of each joint) are imposed on
//!    `u_new` through the Delassus system `G A^-1 G^T` ([`contact`]): sticking rows to zero,
//!    stops speculatively to `(+/-limit - phi) / h`, so a joint lands exactly on its stop and
//!    never passes it. The lateral rows are non-holonomic, so there is no position drift to
//!    correct: their O(h) residual at the new configuration is projected out by the next step,
//!    and no Baumgarte term (which could inject energy) is needed.
//! 5. Wheel speeds and currents follow from `u_new`; positions move with the new velocities
//!    (symplectic Euler), `q_new = q + h u_new`.
//!
//! Energy: with the supply off (`V = 0`) every part of the step is the implicit Euler step of a
//! dissipative linear system with a skew motor coupling (`K_T = K_V`), a projection onto a
//! constraint set that contains zero velocity (sticking, stops), or friction against the new
//! sliding velocity, so it cannot raise `u^T M u / 2 + sum J_eff omega^2 / 2 + sum L i^2 / 2`,
//! but for the O(h^2) change of `M(q)` along the step, which the dissipation outweighs. The
//! integration tests check this, and that a frictionless chain keeps its energy.
//!
//! Step size: 2 ms (five steps per 100 Hz control tick). Everything faster is collapsed stably
//! onto its slow manifold (at 1 ms the current keeps `1 / (1 + h R / L)` = 11 % of a transient
//! per step and transfers exactly its charge; at 2 ms 6 %); the speed loops (30 ms) and the body
//! motion are resolved to first order: going from 1 ms to 0.5 ms moves the poses of a 10 s turn by
//! 12 um (a violent stick-slip fight by about 1 mm), and going from 2 ms to 1 ms changes every
//! metric of the paper's scenarios by less than the tolerances of the simulator's step-halving
//! test (0.1 mm, 1 mrad, 1 % energy). A 1 ms step of the two-module robot costs about 0.6 us in a
//! release build; 2 ms halves the cost of a simulated second.
//!
//! Outputs: the truth's forward and sideways speeds are the velocities the last step solved for,
//! in the frame it solved them in (so a sticking module reports exactly zero slip); poses are at
//! the end of the step.

pub mod chain;
pub mod contact;
pub mod integrator;
pub mod motor;
pub mod speed_loop;
pub mod traction;

use self::chain::heading_index;
use self::contact::{Convergence, Lateral, Stop};
use self::integrator::{Integrator, Model, State, StepReport};
use super::{Drive, DriveError, Reading, Truth, check_setpoints};
use crate::kinematics::{Twist, WheelPair};
use crate::params::Params;
use nalgebra::{DVector, Isometry2, Vector2};

/// Default internal integration step, s (see the module docs for the choice).
pub const DEFAULT_STEP_S: f64 = 2e-3;

/// Tolerance on the joint angle for reporting a joint as resting on its stop, rad.
const AT_STOP_TOLERANCE_RAD: f64 = 1e-9;

/// A state given to [`DynamicPlant`] that it cannot take.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    /// A slice has the wrong length for the chain.
    #[error("{what}: expected {expected} values, got {got}")]
    Length {
        /// Which argument.
        what: &'static str,
        /// Length the chain needs.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A value is NaN or infinite.
    #[error("{what} holds a value that is not finite")]
    NonFinite {
        /// Which argument.
        what: &'static str,
    },
    /// A joint angle lies beyond its stop.
    #[error("joint {joint} at {angle_rad} rad is beyond its stop")]
    BeyondStop {
        /// The joint.
        joint: usize,
        /// Its angle, rad.
        angle_rad: f64,
    },
}

/// Per-wheel and per-module quantities of the last internal step, for tests and telemetry.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Diagnostics {
    /// Terminal voltage the speed loop applied, V.
    pub voltage_v: Vec<WheelPair>,
    /// Slip speed `r_w omega_w - v_contact`, m/s.
    pub slip_m_s: Vec<WheelPair>,
    /// Traction force along the module heading applied over the step, N: the linearised law at
    /// the new slip, within 1 % of `F_max` of the law itself (so it can pass `F_max` by that
    /// much in a step where a wheel breaks loose).
    pub traction_n: Vec<WheelPair>,
    /// Whether each module is sliding sideways.
    pub sliding: Vec<bool>,
    /// Largest number of active-set passes a contact solve needed during the last `step`.
    pub contact_passes: usize,
    /// Whether a contact solve fell back to Gauss-Seidel during the last `step`.
    pub contact_fallback: bool,
    /// Largest number of solves an internal step needed during the last `step` (traction
    /// iterations, see [`integrator`]).
    pub solves: usize,
}

/// The dynamic plant (see the module docs).
#[derive(Debug, Clone)]
pub struct DynamicPlant {
    model: Model,
    step_s: f64,
    supply_v: f64,
    state: State,
    integrator: Integrator,
    report: StepReport,
    /// Wheel-speed setpoints held over the step, rad/s (`2k` right, `2k + 1` left).
    setpoint_rad_s: Vec<f64>,
    supply_enabled: bool,
    time_s: f64,
    /// Module centres and centre velocities, for the truth.
    centres: Vec<Vector2<f64>>,
    centre_velocities: Vec<Vector2<f64>>,
    diagnostics: Diagnostics,
    reading: Reading,
    truth: Truth,
}

impl DynamicPlant {
    /// A plant with the chain straight along +x, the front centre at the origin, every module
    /// rolling at `speed_m_s`, with wheels, currents and speed loops in that steady state.
    pub fn new(params: &Params, speed_m_s: f64) -> Self {
        Self::with_step(params, speed_m_s, DEFAULT_STEP_S)
    }

    /// As [`DynamicPlant::new`], with internal step `step_s` (used if finite and positive,
    /// else the default).
    pub fn with_step(params: &Params, speed_m_s: f64, step_s: f64) -> Self {
        let model = Model::new(params);
        let modules = model.chain.modules();
        let dofs = model.chain.dofs();
        let wheels = 2 * modules;
        let motor = &params.motor;
        let wheel_rad_s = speed_m_s / params.geometry.wheel_radius_m;
        // Steady rolling on a hull that resists nothing: no slip, no traction, the winding
        // current that balances the wheel friction, and the integral at the voltage it needs.
        let steady_v =
            motor::no_load_voltage_v(motor, wheel_rad_s).clamp(-motor.supply_v, motor.supply_v);
        let mut velocities = DVector::zeros(dofs);
        velocities[0] = speed_m_s;
        let state = State {
            coordinates: DVector::zeros(dofs),
            velocities,
            wheel_rad_s: vec![wheel_rad_s; wheels],
            current_a: vec![motor::no_load_current_a(motor, wheel_rad_s); wheels],
            integral_v: vec![steady_v; wheels],
            lateral: vec![Lateral::Stick; modules],
            stops: vec![Stop::Free; modules - 1],
            battery_energy_j: 0.0,
        };
        let mut report = StepReport::new(modules);
        report.voltage_v.fill(steady_v);
        let mut plant = Self {
            integrator: Integrator::new(&model, &state.coordinates),
            model,
            step_s: if step_s.is_finite() && step_s > 0.0 {
                step_s
            } else {
                DEFAULT_STEP_S
            },
            supply_v: motor.supply_v,
            state,
            report,
            setpoint_rad_s: vec![wheel_rad_s; wheels],
            supply_enabled: true,
            time_s: 0.0,
            centres: vec![Vector2::zeros(); modules],
            centre_velocities: vec![Vector2::zeros(); modules],
            diagnostics: Diagnostics {
                voltage_v: vec![WheelPair::default(); modules],
                slip_m_s: vec![WheelPair::default(); modules],
                traction_n: vec![WheelPair::default(); modules],
                sliding: vec![false; modules],
                contact_passes: 0,
                contact_fallback: false,
                solves: 0,
            },
            reading: Reading::zeroed(modules),
            truth: Truth::zeroed(modules),
        };
        plant.measure_body_velocities();
        plant.refresh_outputs();
        plant
    }

    /// The internal integration step, s.
    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// Connects (`true`) or disconnects the motor supply. Disconnected, the H-bridges hold every
    /// motor's terminals at 0 V (the windings short-circuited, so the motors brake), the speed
    /// loops are off and the reading shows 0 V; the loops' integrals restart from zero.
    pub fn set_supply_enabled(&mut self, enabled: bool) {
        if !enabled {
            self.state.integral_v.fill(0.0);
            self.report.voltage_v.fill(0.0);
        }
        self.supply_enabled = enabled;
        self.refresh_outputs();
    }

    /// Sets the coordinates `q = (x_0, y_0, theta_0, ..., theta_{N-1})` (front centre, m, and
    /// headings, rad), keeping the velocities.
    pub fn set_coordinates(&mut self, q: &[f64]) -> Result<(), StateError> {
        check_values("coordinates", q, self.model.chain.dofs())?;
        let limit = self.model.joint_max_rad;
        for joint in 0..self.model.chain.modules() - 1 {
            let angle_rad = q[heading_index(joint)] - q[heading_index(joint + 1)];
            if angle_rad.abs() > limit {
                return Err(StateError::BeyondStop { joint, angle_rad });
            }
        }
        self.state.coordinates.copy_from_slice(q);
        self.integrator.sync(&self.state.coordinates);
        self.measure_body_velocities();
        self.refresh_outputs();
        Ok(())
    }

    /// Sets the velocities `q'` (front centre, m/s, and turn rates, rad/s) and the wheel speeds,
    /// rad/s, as an arbitrary initial condition: they need not satisfy the contact constraints
    /// (the next step resolves them, as an impact would).
    pub fn set_velocities(
        &mut self,
        q_dot: &[f64],
        wheel_speeds: &[WheelPair],
    ) -> Result<(), StateError> {
        let modules = self.model.chain.modules();
        check_values("q_dot", q_dot, self.model.chain.dofs())?;
        if wheel_speeds.len() != modules {
            return Err(StateError::Length {
                what: "wheel_speeds",
                expected: modules,
                got: wheel_speeds.len(),
            });
        }
        if wheel_speeds
            .iter()
            .any(|w| !(w.right.is_finite() && w.left.is_finite()))
        {
            return Err(StateError::NonFinite {
                what: "wheel_speeds",
            });
        }
        self.state.velocities.copy_from_slice(q_dot);
        for (k, pair) in wheel_speeds.iter().enumerate() {
            self.state.wheel_rad_s[2 * k] = pair.right;
            self.state.wheel_rad_s[2 * k + 1] = pair.left;
        }
        self.measure_body_velocities();
        self.refresh_outputs();
        Ok(())
    }

    /// Kinetic energy, J: the bodies (`sum m |p_k'|^2 / 2 + I_k theta_k'^2 / 2`), the wheels with
    /// their reflected rotors (`J_eff omega^2 / 2`) and the windings' magnetic energy
    /// (`L i^2 / 2`).
    pub fn kinetic_energy_j(&self) -> f64 {
        let motor = &self.model.motor;
        let bodies = self
            .model
            .chain
            .kinetic_energy_j(&self.state.velocities, self.integrator.headings());
        let wheels: f64 = self
            .state
            .wheel_rad_s
            .iter()
            .map(|w| 0.5 * motor.reflected_inertia_kg_m2() * w * w)
            .sum();
        let windings: f64 = self
            .state
            .current_a
            .iter()
            .map(|i| 0.5 * motor.inductance_h * i * i)
            .sum();
        bodies + wheels + windings
    }

    /// Coordinates `q`.
    pub fn coordinates(&self) -> &[f64] {
        self.state.coordinates.as_slice()
    }

    /// Velocities `q'`.
    pub fn velocities(&self) -> &[f64] {
        self.state.velocities.as_slice()
    }

    /// Per-wheel quantities of the last internal step.
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }

    /// Forward and lateral speed of every centre at the current headings, for a state that was
    /// set rather than integrated.
    fn measure_body_velocities(&mut self) {
        let headings = self.integrator.headings();
        self.model.chain.centre_velocities(
            &self.state.velocities,
            headings,
            &mut self.centre_velocities,
        );
        for (k, velocity) in self.centre_velocities.iter().enumerate() {
            self.report.forward_m_s[k] = velocity.dot(&headings.forward(k));
            self.report.lateral_m_s[k] = velocity.dot(&headings.left(k));
        }
    }

    /// Writes the reading, the truth and the diagnostics from the state.
    fn refresh_outputs(&mut self) {
        let modules = self.model.chain.modules();
        let limit = self.model.joint_max_rad;
        let pair = |v: &[f64], k: usize| WheelPair {
            right: v[2 * k],
            left: v[2 * k + 1],
        };
        let (state, report) = (&self.state, &self.report);
        self.model.chain.centres(
            &state.coordinates,
            self.integrator.headings(),
            &mut self.centres,
        );
        for k in 0..modules {
            let theta = state.coordinates[heading_index(k)];
            let turn_rate = state.velocities[heading_index(k)];
            self.reading.wheel_rad_s[k] = pair(&state.wheel_rad_s, k);
            self.reading.yaw_rate_rad_s[k] = turn_rate;
            self.reading.motor_current_a[k] = pair(&state.current_a, k);
            self.truth.poses[k] = Isometry2::new(self.centres[k], theta);
            self.truth.twists[k] = Twist::new(report.forward_m_s[k], turn_rate);
            self.truth.lateral_slip_m_s[k] = report.lateral_m_s[k];
            self.diagnostics.voltage_v[k] = pair(&report.voltage_v, k);
            self.diagnostics.slip_m_s[k] = pair(&report.slip_m_s, k);
            self.diagnostics.traction_n[k] = pair(&report.traction_n, k);
            self.diagnostics.sliding[k] = matches!(state.lateral[k], Lateral::Slide { .. });
        }
        for j in 0..modules - 1 {
            let phi = state.coordinates[heading_index(j)] - state.coordinates[heading_index(j + 1)];
            self.reading.joint_rad[j] = phi;
            self.truth.joint_at_stop[j] =
                state.stops[j] != Stop::Free && phi.abs() >= limit - AT_STOP_TOLERANCE_RAD;
        }
        self.reading.supply_v = if self.supply_enabled {
            self.supply_v
        } else {
            0.0
        };
        self.truth.time_s = self.time_s;
        self.truth.battery_energy_j = Some(state.battery_energy_j);
    }
}

impl Drive for DynamicPlant {
    fn modules(&self) -> usize {
        self.model.chain.modules()
    }

    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError> {
        check_setpoints(setpoints, self.model.chain.modules())?;
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return Err(DriveError::Step(format!(
                "dynamic plant: dt_s must be finite and >= 0, got {dt_s}"
            )));
        }
        for (k, pair) in setpoints.iter().enumerate() {
            self.setpoint_rad_s[2 * k] = pair.right;
            self.setpoint_rad_s[2 * k + 1] = pair.left;
        }
        self.diagnostics.contact_passes = 0;
        self.diagnostics.contact_fallback = false;
        self.diagnostics.solves = 0;
        if dt_s > 0.0 {
            // Equal internal steps no longer than step_s; the slack keeps 0.01 / 0.001 at 10.
            let count = ((dt_s / self.step_s) * (1.0 - 1e-12)).ceil().max(1.0);
            let h = dt_s / count;
            for _ in 0..count as usize {
                self.integrator
                    .step(
                        &self.model,
                        &mut self.state,
                        &self.setpoint_rad_s,
                        self.supply_enabled,
                        h,
                        &mut self.report,
                    )
                    .map_err(|e| DriveError::Step(format!("dynamic plant: {e}")))?;
                match self.report.contact {
                    Convergence::ActiveSet(passes) => {
                        self.diagnostics.contact_passes =
                            self.diagnostics.contact_passes.max(passes);
                    }
                    Convergence::GaussSeidel(_) => self.diagnostics.contact_fallback = true,
                }
                self.diagnostics.solves = self.diagnostics.solves.max(self.report.solves);
            }
            // The clock advances by dt_s exactly, free of the rounding of the substeps' sum.
            self.time_s += dt_s;
        }
        self.refresh_outputs();
        Ok(())
    }

    fn reading(&self) -> &Reading {
        &self.reading
    }

    fn truth(&self) -> Option<&Truth> {
        Some(&self.truth)
    }
}

/// Checks a state slice's length and values.
fn check_values(what: &'static str, values: &[f64], expected: usize) -> Result<(), StateError> {
    if values.len() != expected {
        return Err(StateError::Length {
            what,
            expected,
            got: values.len(),
        });
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err(StateError::NonFinite { what });
    }
    Ok(())
}
