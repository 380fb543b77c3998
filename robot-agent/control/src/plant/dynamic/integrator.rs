//! The semi-implicit step: one symmetric linear solve for the new velocities, with the wheels
//! and windings eliminated and the contacts imposed on the constraint-space system.
//!
//! Unknowns over a step of `h`: the new velocities `u` (chain), `omega` (wheels) and `i`
//! (windings), and the contact impulses `lambda`. Implicit Euler, linear in all of them:
//! - chain: `M (u - u0) = h (-bias(q0, u0) + sum_w W_w^T F_w) + G^T lambda`;
//! - wheel: `J_eff (omega - omega0) = h (N K_T i - b omega - r_w F)`;
//! - winding: `L (i - i0) = h (V - R i - K_V N omega)`, i.e. `i = a i0 + b_v V - g omega`
//!   ([`CurrentStep`]);
//! - traction: `F = sigma (r_w omega - W u)`, `sigma = F(s)/s` the secant slope of the law.
//!
//! Eliminating `i` then `omega` (each wheel's equation is scalar in its `omega` given `u`):
//! `omega = (g_w + h sigma r_w W u) / D_w`, with `D_w = J_eff + h (b + N K_T g + sigma r_w^2)` and
//! `g_w = J_eff omega0 + h N K_T (a i0 + b_v V)`; the chain equation becomes `A u = b + G^T
//! lambda` with `A = M + h sum_w kappa_w W_w^T W_w`, `kappa_w = sigma (J_eff + h (b + N K_T g)) /
//! D_w`, and `b = M u0 - h bias + h sum_w (sigma r_w g_w / D_w) W_w^T`. `A` is symmetric positive
//! definite. With `A = L L^T`, `z = L^-1 b` and `Z = L^-1 G^T`, the contact rows see
//! `v = Z^T z + Z^T Z lambda` ([`contact`](super::contact)), and then `u = L^-T (z + Z lambda)`.
//!
//! The secant is taken at the slip of the step's start. Where the slip changes so much over the
//! step that the linearised force misses the law at the new slip by more than 1 % of `F_max`
//! (a wheel breaking loose or gripping again), the step is solved again with the secant at the
//! new slip: this Picard iteration converges to the fully implicit traction (its rate is
//! `h (sigma - F') / (m + h sigma)` < 1 per iteration for a wheel on a body of mass `m`) and every
//! iterate keeps the step dissipative. Smooth rolling never needs it.

use super::chain::{Chain, Headings, heading_index};
use super::contact::{ContactError, ContactProblem, ContactSolver, Convergence, Lateral, Stop};
use super::motor::CurrentStep;
use super::speed_loop::{SpeedLoopGains, speed_loop};
use super::traction::TractionLaw;
use crate::params::{Geometry, Motor, Params};
use nalgebra::{Cholesky, DMatrix, DVector};

/// Largest miss of the linearised traction against the law at the new slip, as a share of
/// `F_max`, before the step is solved again with the secant at the new slip.
const TRACTION_TOLERANCE: f64 = 0.01;
/// Most solves of one step (the first, and Picard iterations on the traction).
const TRACTION_SOLVES: usize = 4;

/// The plant's constant description, as the step uses it.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// Chain mechanics.
    pub chain: Chain,
    /// Wheel traction law.
    pub traction: TractionLaw,
    /// Speed-loop gains of the motor controller.
    pub gains: SpeedLoopGains,
    /// Motor, gearbox and supply.
    pub motor: Motor,
    /// Geometry.
    pub geometry: Geometry,
    /// Lateral friction limit of a module, N.
    pub lateral_friction_limit_n: f64,
    /// Joint range, +/- rad.
    pub joint_max_rad: f64,
}

impl Model {
    /// The model of `params`.
    pub fn new(params: &Params) -> Self {
        Self {
            chain: Chain::new(params),
            traction: TractionLaw::from_contact(&params.contact),
            gains: SpeedLoopGains::tuned(&params.motor),
            motor: params.motor,
            geometry: params.geometry,
            lateral_friction_limit_n: params.contact.lateral_friction_limit_n,
            joint_max_rad: params.limits.joint_max_rad,
        }
    }
}

/// The state a step advances. Wheel quantities are indexed `2k` (right) and `2k + 1` (left).
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Coordinates `q = (x_0, y_0, theta_0, ..., theta_{N-1})`.
    pub coordinates: DVector<f64>,
    /// Velocities `q'`.
    pub velocities: DVector<f64>,
    /// Wheel speeds, rad/s.
    pub wheel_rad_s: Vec<f64>,
    /// Winding currents, A.
    pub current_a: Vec<f64>,
    /// Speed-loop integrals, V.
    pub integral_v: Vec<f64>,
    /// Lateral contact state of each module.
    pub lateral: Vec<Lateral>,
    /// End-stop state of each joint.
    pub stops: Vec<Stop>,
    /// Energy drawn from the battery, J.
    pub battery_energy_j: f64,
}

/// What the last step did, besides advancing the state.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// Terminal voltage of each wheel's motor, V.
    pub voltage_v: Vec<f64>,
    /// Slip speed of each wheel at the end of the step, m/s.
    pub slip_m_s: Vec<f64>,
    /// Traction of each wheel applied over the step, N.
    pub traction_n: Vec<f64>,
    /// Forward speed of each centre, m/s (new velocities, in the step's frame).
    pub forward_m_s: Vec<f64>,
    /// Sideways speed of each centre, m/s (new velocities, in the frame the contact held).
    pub lateral_m_s: Vec<f64>,
    /// How the contact solve ended (of the last traction solve).
    pub contact: Convergence,
    /// Solves the step needed (1 unless the traction was iterated).
    pub solves: usize,
}

impl StepReport {
    /// A zeroed report for `modules` modules.
    pub fn new(modules: usize) -> Self {
        Self {
            voltage_v: vec![0.0; 2 * modules],
            slip_m_s: vec![0.0; 2 * modules],
            traction_n: vec![0.0; 2 * modules],
            forward_m_s: vec![0.0; modules],
            lateral_m_s: vec![0.0; modules],
            contact: Convergence::ActiveSet(0),
            solves: 0,
        }
    }
}

/// A step that could not be solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StepError {
    /// The step matrix `A` is not positive definite (only a non-finite state makes it so).
    #[error("the step matrix is not positive definite (non-finite state?)")]
    NotPositiveDefinite,
    /// The contact system could not be solved.
    #[error(transparent)]
    Contact(#[from] ContactError),
}

/// The preallocated storage of the step, and the headings of the state's coordinates.
#[derive(Debug, Clone)]
pub struct Integrator {
    headings: Headings,
    /// `M(q0)`.
    mass: DMatrix<f64>,
    /// `M u0 - h bias`.
    momentum: DVector<f64>,
    /// Velocity-product force.
    bias: DVector<f64>,
    /// `A`, then its Cholesky factor.
    system: DMatrix<f64>,
    /// `b`, then `z = L^-1 b`, then `z + Z lambda`, then the new velocities.
    rhs: DVector<f64>,
    /// Contact-point rows `W` as contiguous columns.
    wheel_columns: DMatrix<f64>,
    /// Contact rows `G` as columns: lateral rows, then the constant joint rows.
    constraint_columns: DMatrix<f64>,
    /// `Z = L^-1 G^T`.
    reduced: DMatrix<f64>,
    /// `Z^T Z`.
    delassus: DMatrix<f64>,
    /// `Z^T z`.
    free_velocity: DVector<f64>,
    upper_rate_rad_s: Vec<f64>,
    lower_rate_rad_s: Vec<f64>,
    /// Per wheel: secant slope, `D_w`, `g_w`, and the new contact speed, wheel speed and slip.
    secant_n_s_m: Vec<f64>,
    denominator: Vec<f64>,
    drive: Vec<f64>,
    contact_m_s: Vec<f64>,
    new_wheel_rad_s: Vec<f64>,
    new_slip_m_s: Vec<f64>,
    contact: ContactSolver,
}

impl Integrator {
    /// Storage for `model`'s chain, with headings for `coordinates`.
    pub fn new(model: &Model, coordinates: &DVector<f64>) -> Self {
        let modules = model.chain.modules();
        let dofs = model.chain.dofs();
        let (wheels, joints) = (2 * modules, modules - 1);
        let rows = modules + joints;
        let mut constraint_columns = DMatrix::zeros(dofs, rows);
        for j in 0..joints {
            // Joint rate phi_j' = theta_j' - theta_{j+1}': a constant row.
            constraint_columns[(heading_index(j), modules + j)] = 1.0;
            constraint_columns[(heading_index(j + 1), modules + j)] = -1.0;
        }
        let mut headings = Headings::new(modules);
        headings.update(coordinates);
        Self {
            headings,
            mass: DMatrix::zeros(dofs, dofs),
            momentum: DVector::zeros(dofs),
            bias: DVector::zeros(dofs),
            system: DMatrix::zeros(dofs, dofs),
            rhs: DVector::zeros(dofs),
            wheel_columns: DMatrix::zeros(dofs, wheels),
            constraint_columns,
            reduced: DMatrix::zeros(dofs, rows),
            delassus: DMatrix::zeros(rows, rows),
            free_velocity: DVector::zeros(rows),
            upper_rate_rad_s: vec![0.0; joints],
            lower_rate_rad_s: vec![0.0; joints],
            secant_n_s_m: vec![0.0; wheels],
            denominator: vec![0.0; wheels],
            drive: vec![0.0; wheels],
            contact_m_s: vec![0.0; wheels],
            new_wheel_rad_s: vec![0.0; wheels],
            new_slip_m_s: vec![0.0; wheels],
            contact: ContactSolver::new(modules, joints),
        }
    }

    /// Headings of the coordinates last stepped to or synchronised.
    pub fn headings(&self) -> &Headings {
        &self.headings
    }

    /// Recomputes the headings after the coordinates were set from outside.
    pub fn sync(&mut self, coordinates: &DVector<f64>) {
        self.headings.update(coordinates);
    }

    /// Advances `state` by `h` with wheel-speed setpoints `setpoint_rad_s` (`2k` right, `2k + 1`
    /// left); `supply_enabled: false` holds every terminal at 0 V.
    pub fn step(
        &mut self,
        model: &Model,
        state: &mut State,
        setpoint_rad_s: &[f64],
        supply_enabled: bool,
        h: f64,
        report: &mut StepReport,
    ) -> Result<(), StepError> {
        let modules = model.chain.modules();
        let r_w = model.geometry.wheel_radius_m;
        let current = CurrentStep::new(&model.motor, h);

        // The speed loops sample the encoders and hold their voltages over the step.
        for (w, voltage_v) in report.voltage_v.iter_mut().enumerate() {
            *voltage_v = if supply_enabled {
                let out = speed_loop(
                    &model.gains,
                    state.integral_v[w],
                    setpoint_rad_s[w],
                    state.wheel_rad_s[w],
                    h,
                );
                state.integral_v[w] = out.integral_v;
                out.voltage_v
            } else {
                0.0
            };
        }

        self.prepare(model, state, h);
        let mut solves = 0;
        let convergence = loop {
            solves += 1;
            let convergence =
                self.solve_velocities(model, state, &report.voltage_v, &current, h)?;
            // The new wheel speeds and slips, and how far the linearised traction is off the law.
            let mut worst_miss: f64 = 0.0;
            let velocities = self.rhs.as_slice();
            for w in 0..2 * modules {
                let contact_m_s = dot(column(&self.wheel_columns, w), velocities);
                let sigma = self.secant_n_s_m[w];
                let wheel = (self.drive[w] + h * sigma * r_w * contact_m_s) / self.denominator[w];
                let slip = r_w * wheel - contact_m_s;
                worst_miss = worst_miss.max((sigma * slip - model.traction.force_n(slip)).abs());
                (
                    self.contact_m_s[w],
                    self.new_wheel_rad_s[w],
                    self.new_slip_m_s[w],
                ) = (contact_m_s, wheel, slip);
            }
            if worst_miss <= TRACTION_TOLERANCE * model.traction.max_n || solves == TRACTION_SOLVES
            {
                break convergence;
            }
            for w in 0..2 * modules {
                self.secant_n_s_m[w] = model.traction.secant_n_s_m(self.new_slip_m_s[w]);
            }
        };
        report.contact = convergence;
        report.solves = solves;

        // Commit: velocities, wheels, windings, battery, and what the step reports.
        state.velocities.copy_from(&self.rhs);
        for w in 0..2 * modules {
            let wheel = self.new_wheel_rad_s[w];
            state.wheel_rad_s[w] = wheel;
            state.current_a[w] = current.current_a(state.current_a[w], report.voltage_v[w], wheel);
            state.battery_energy_j += h * report.voltage_v[w] * state.current_a[w];
            report.slip_m_s[w] = self.new_slip_m_s[w];
            report.traction_n[w] = self.secant_n_s_m[w] * self.new_slip_m_s[w];
        }
        for k in 0..modules {
            // A centre moves forward at the mean of its two contact points' speeds.
            report.forward_m_s[k] = 0.5 * (self.contact_m_s[2 * k] + self.contact_m_s[2 * k + 1]);
            report.lateral_m_s[k] = self.contact.velocity()[k];
        }

        // Positions with the new velocities (symplectic Euler); a rounding guard keeps the
        // stops exact (the speculative stop rates already land a joint on its stop).
        state.coordinates.axpy(h, &state.velocities, 1.0);
        let limit = model.joint_max_rad;
        for j in 0..modules.saturating_sub(1) {
            let (a, b) = (heading_index(j), heading_index(j + 1));
            let phi = state.coordinates[a] - state.coordinates[b];
            if phi.abs() > limit {
                state.coordinates[b] = state.coordinates[a] - limit.copysign(phi);
            }
        }
        self.headings.update(&state.coordinates);
        Ok(())
    }

    /// The parts of the step that do not depend on the traction linearisation: `M`, the
    /// momentum side, the contact rows, the stop rates, and the secant at the current slip.
    fn prepare(&mut self, model: &Model, state: &State, h: f64) {
        let chain = &model.chain;
        let (modules, dofs) = (chain.modules(), chain.dofs());
        let r_w = model.geometry.wheel_radius_m;
        let half_width = model.geometry.width_m / 2.0;

        chain.mass_matrix(&self.headings, &mut self.mass);
        self.momentum.gemv(1.0, &self.mass, &state.velocities, 0.0);
        chain.bias(&self.headings, &state.velocities, &mut self.bias);
        self.momentum.axpy(-h, &self.bias, 1.0);

        // Contact points: the forward row of the centre, +/- (w/2) on the heading's rate.
        let columns = self.wheel_columns.as_mut_slice();
        for k in 0..modules {
            let right = 2 * k * dofs;
            chain.centre_row(k, true, &self.headings, &mut columns[right..right + dofs]);
            columns.copy_within(right..right + dofs, right + dofs);
            columns[right + heading_index(k)] += half_width;
            columns[right + dofs + heading_index(k)] -= half_width;
        }
        for w in 0..2 * modules {
            let contact_m_s = dot(column(&self.wheel_columns, w), state.velocities.as_slice());
            self.secant_n_s_m[w] = model
                .traction
                .secant_n_s_m(r_w * state.wheel_rad_s[w] - contact_m_s);
        }

        // Lateral rows of the centres; speculative stop rates land a joint exactly on its stop.
        let constraints = self.constraint_columns.as_mut_slice();
        for k in 0..modules {
            chain.centre_row(
                k,
                false,
                &self.headings,
                &mut constraints[k * dofs..(k + 1) * dofs],
            );
        }
        let limit = model.joint_max_rad;
        for j in 0..modules.saturating_sub(1) {
            let phi = state.coordinates[heading_index(j)] - state.coordinates[heading_index(j + 1)];
            self.upper_rate_rad_s[j] = (limit - phi).max(0.0) / h;
            self.lower_rate_rad_s[j] = (-limit - phi).min(0.0) / h;
        }
    }

    /// Assembles `A u = b + G^T lambda` with the current secants, imposes the contacts and
    /// leaves the new velocities in `rhs`.
    fn solve_velocities(
        &mut self,
        model: &Model,
        state: &mut State,
        voltage_v: &[f64],
        current: &CurrentStep,
        h: f64,
    ) -> Result<Convergence, StepError> {
        let dofs = model.chain.dofs();
        let motor = &model.motor;
        let r_w = model.geometry.wheel_radius_m;
        let inertia = motor.reflected_inertia_kg_m2();
        let torque_per_a = motor.gear_ratio * motor.torque_constant_n_m_a;
        // Wheel-side damping over the step: viscous friction and the winding's back-EMF current.
        let braking = motor.wheel_friction_n_m_s_rad + torque_per_a * current.per_wheel_rad_s;

        // Eliminate each wheel: A += h kappa W^T W (lower triangle only: the factorisation reads
        // no other), b += h sigma r_w g_w / D_w W^T.
        self.system.copy_from(&self.mass);
        self.rhs.copy_from(&self.momentum);
        let system = self.system.as_mut_slice();
        for (w, &voltage_v) in voltage_v.iter().enumerate() {
            let sigma = self.secant_n_s_m[w];
            let denominator = inertia + h * (braking + sigma * r_w * r_w);
            let drive = inertia * state.wheel_rad_s[w]
                + h * torque_per_a
                    * (current.decay * state.current_a[w] + current.per_volt_a_v * voltage_v);
            let stiffness = h * sigma * (inertia + h * braking) / denominator;
            let push = h * sigma * r_w * drive / denominator;
            let column = column(&self.wheel_columns, w);
            for j in 0..dofs {
                self.rhs[j] += push * column[j];
                let scaled = stiffness * column[j];
                for i in j..dofs {
                    system[j * dofs + i] += scaled * column[i];
                }
            }
            self.denominator[w] = denominator;
            self.drive[w] = drive;
        }

        // A = L L^T; z = L^-1 b, Z = L^-1 G^T: forward substitutions only.
        let system = std::mem::replace(&mut self.system, DMatrix::zeros(0, 0));
        let Some(factor) = Cholesky::new(system) else {
            self.system = DMatrix::zeros(dofs, dofs);
            return Err(StepError::NotPositiveDefinite);
        };
        let lower = factor.l_dirty();
        lower.solve_lower_triangular_unchecked_mut(&mut self.rhs);
        self.reduced.copy_from(&self.constraint_columns);
        lower.solve_lower_triangular_unchecked_mut(&mut self.reduced);
        for r in 0..self.reduced.ncols() {
            let zr = column(&self.reduced, r);
            self.free_velocity[r] = dot(zr, self.rhs.as_slice());
            for c in 0..=r {
                let entry = dot(zr, column(&self.reduced, c));
                self.delassus[(r, c)] = entry;
                self.delassus[(c, r)] = entry;
            }
        }

        // Stick-slip and end stops; then u = L^-T (z + Z lambda).
        let problem = ContactProblem {
            delassus: &self.delassus,
            free_velocity: &self.free_velocity,
            lateral_impulse_max_n_s: model.lateral_friction_limit_n * h,
            upper_rate_rad_s: &self.upper_rate_rad_s,
            lower_rate_rad_s: &self.lower_rate_rad_s,
        };
        let solved = self
            .contact
            .solve(&problem, &mut state.lateral, &mut state.stops);
        if solved.is_ok() {
            self.rhs
                .gemv(1.0, &self.reduced, self.contact.impulse(), 1.0);
            lower.tr_solve_lower_triangular_unchecked_mut(&mut self.rhs);
        }
        self.system = factor.unpack_dirty();
        Ok(solved?)
    }
}

/// Column `c` of a column-major matrix, as a slice.
fn column(matrix: &DMatrix<f64>, c: usize) -> &[f64] {
    let rows = matrix.nrows();
    &matrix.as_slice()[c * rows..(c + 1) * rows]
}

/// `a . b` for slices of one length.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
