//! Velocity-level contact: friction-limited lateral sticking of each module and one-sided
//! joint end stops, solved exactly on the constraint-space (Delassus) system.
//!
//! The integrator hands over the constraint rows' velocities as an affine function of the
//! constraint impulses, `v = v_free + D lambda` with `D = G A^-1 G^T` symmetric positive
//! semi-definite, and this module finds impulses that satisfy, row by row:
//! - lateral row of a module (its centre's sideways velocity): either it sticks, `v = 0` with
//!   `|lambda| <= lambda_max` (friction limit times the step), or it slides, `lambda =
//!   -lambda_max sign(v)` (Coulomb friction opposing the sliding, `sign(v)` the slide direction);
//! - joint row (the joint-angle rate): free, `lambda = 0` with `lower <= v <= upper`; or on the
//!   upper stop, `v = upper` with `lambda <= 0` (the stop can only push the joint back); or on the
//!   lower stop, `v = lower` with `lambda >= 0`. The targets are speculative: `upper = (limit -
//!   phi) / h`, so the joint lands exactly on its stop at the end of the step and never passes it.
//!
//! Method: active sets, as in a stick-slip friction solver. Solve the equalities of the current
//! guess with the other impulses known; clamp any sticking multiplier beyond its limit (the
//! module slides, opposite to the force it needed); let a sliding module whose new lateral speed
//! has reversed or vanished stick again; release a stop that pulls, engage one that the joint
//! would pass; repeat until nothing changes. The guess starts from the previous step's, so one
//! pass is usual. Should the guesses cycle, projected Gauss-Seidel (which converges for any
//! positive definite `D`) finishes the job from the last impulses.

use nalgebra::{Cholesky, DMatrix, DVector};

/// Lateral contact state of a module.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lateral {
    /// No sideways velocity; the friction needed is within the limit.
    Stick,
    /// Sliding sideways; `direction` is the sign (+1 left, -1 right) of the sliding velocity,
    /// and friction of the full limit opposes it.
    Slide {
        /// +1.0 or -1.0.
        direction: f64,
    },
}

/// End-stop state of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// Between the stops.
    Free,
    /// On the `+limit` stop.
    Upper,
    /// On the `-limit` stop.
    Lower,
}

/// The constraint-space system of one step.
#[derive(Debug, Clone, Copy)]
pub struct ContactProblem<'a> {
    /// `D = G A^-1 G^T`, lateral rows first, then joint rows.
    pub delassus: &'a DMatrix<f64>,
    /// Row velocities with no constraint impulse, `G A^-1 b`.
    pub free_velocity: &'a DVector<f64>,
    /// Largest lateral friction impulse of a module over the step, N s.
    pub lateral_impulse_max_n_s: f64,
    /// Largest joint rate that keeps each joint within `+limit` at the end of the step, rad/s.
    pub upper_rate_rad_s: &'a [f64],
    /// Smallest joint rate that keeps each joint within `-limit` at the end of the step, rad/s.
    pub lower_rate_rad_s: &'a [f64],
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Convergence {
    /// The active sets settled after this many passes.
    ActiveSet(usize),
    /// The active sets cycled; projected Gauss-Seidel finished with this many sweeps.
    GaussSeidel(usize),
}

/// The constraint system could not be factorised (non-finite input).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the contact constraint system is not positive definite (non-finite state?)")]
pub struct ContactError;

/// Relative diagonal regularisation of the equality system. It keeps redundant constraint sets
/// (a long chain with every joint on a stop has more rows than degrees of freedom) solvable, at a
/// constraint error of 1e-10 of the row's own scale.
const REGULARISATION: f64 = 1e-10;
/// Slack on the activation tests, so that rounding cannot flip a state back and forth.
const SLACK: f64 = 1e-12;
/// Passes of the active-set loop before falling back to Gauss-Seidel.
const ACTIVE_SET_PASSES: usize = 24;
/// Largest number of Gauss-Seidel sweeps.
const GAUSS_SEIDEL_SWEEPS: usize = 500;

/// Preallocated storage for the contact solve of a chain.
#[derive(Debug, Clone)]
pub struct ContactSolver {
    lateral_rows: usize,
    system: DMatrix<f64>,
    rhs: DVector<f64>,
    impulse: DVector<f64>,
    velocity: DVector<f64>,
    /// Per row: whether its impulse is unknown (an equality row), and its velocity target.
    unknown: Vec<bool>,
    target: Vec<f64>,
}

impl ContactSolver {
    /// Storage for `lateral_rows` lateral and `joint_rows` joint rows.
    pub fn new(lateral_rows: usize, joint_rows: usize) -> Self {
        let m = lateral_rows + joint_rows;
        Self {
            lateral_rows,
            system: DMatrix::zeros(m, m),
            rhs: DVector::zeros(m),
            impulse: DVector::zeros(m),
            velocity: DVector::zeros(m),
            unknown: vec![false; m],
            target: vec![0.0; m],
        }
    }

    /// Impulses of the last solve, N s (lateral rows) and N m s (joint rows).
    pub fn impulse(&self) -> &DVector<f64> {
        &self.impulse
    }

    /// Row velocities after the last solve, `v_free + D lambda`.
    pub fn velocity(&self) -> &DVector<f64> {
        &self.velocity
    }

    /// Solves `problem`, starting from and updating the states `lateral` and `stops`.
    pub fn solve(
        &mut self,
        problem: &ContactProblem<'_>,
        lateral: &mut [Lateral],
        stops: &mut [Stop],
    ) -> Result<Convergence, ContactError> {
        for pass in 1..=ACTIVE_SET_PASSES {
            self.solve_equalities(problem, lateral, stops)?;
            if !self.update_states(problem, lateral, stops) {
                return Ok(Convergence::ActiveSet(pass));
            }
        }
        let sweeps = self.gauss_seidel(problem);
        self.states_from_impulses(problem, lateral, stops);
        Ok(Convergence::GaussSeidel(sweeps))
    }

    /// Sorts the rows by the current states: an equality row gets its target and an unknown
    /// impulse; any other row gets its known impulse (full friction of a slide, zero off a stop).
    fn assign_roles(&mut self, problem: &ContactProblem<'_>, lateral: &[Lateral], stops: &[Stop]) {
        for (i, state) in lateral.iter().enumerate() {
            (self.unknown[i], self.target[i], self.impulse[i]) = match *state {
                Lateral::Stick => (true, 0.0, 0.0),
                Lateral::Slide { direction } => {
                    (false, 0.0, -direction * problem.lateral_impulse_max_n_s)
                }
            };
        }
        for (j, state) in stops.iter().enumerate() {
            let i = self.lateral_rows + j;
            (self.unknown[i], self.target[i], self.impulse[i]) = match *state {
                Stop::Free => (false, 0.0, 0.0),
                Stop::Upper => (true, problem.upper_rate_rad_s[j], 0.0),
                Stop::Lower => (true, problem.lower_rate_rad_s[j], 0.0),
            };
        }
    }

    /// Solves the equality rows with the other impulses known; fills `impulse` and `velocity`.
    fn solve_equalities(
        &mut self,
        problem: &ContactProblem<'_>,
        lateral: &[Lateral],
        stops: &[Stop],
    ) -> Result<(), ContactError> {
        self.assign_roles(problem, lateral, stops);
        let d = problem.delassus;
        let m = self.rhs.len();
        // Equality rows get D_EE (regularised) and the known impulses' effect on the right;
        // known rows get an identity row, so the system keeps its size and solves to zero there.
        for i in 0..m {
            if self.unknown[i] {
                let mut rhs = self.target[i] - problem.free_velocity[i];
                for j in 0..m {
                    if self.unknown[j] {
                        self.system[(i, j)] = d[(i, j)];
                    } else {
                        self.system[(i, j)] = 0.0;
                        rhs -= d[(i, j)] * self.impulse[j];
                    }
                }
                self.system[(i, i)] += REGULARISATION * d[(i, i)].abs() + f64::MIN_POSITIVE;
                self.rhs[i] = rhs;
            } else {
                for j in 0..m {
                    self.system[(i, j)] = if i == j { 1.0 } else { 0.0 };
                }
                self.rhs[i] = 0.0;
            }
        }
        let system = std::mem::replace(&mut self.system, DMatrix::zeros(0, 0));
        match Cholesky::new(system) {
            Some(factor) => {
                factor.solve_mut(&mut self.rhs);
                self.system = factor.unpack_dirty();
            }
            None => {
                self.system = DMatrix::zeros(m, m);
                return Err(ContactError);
            }
        }
        for i in 0..m {
            if self.unknown[i] {
                self.impulse[i] = self.rhs[i];
            }
        }
        self.velocity.copy_from(problem.free_velocity);
        self.velocity.gemv(1.0, d, &self.impulse, 1.0);
        Ok(())
    }

    /// Moves every row whose state the last solve contradicts; returns whether any moved.
    fn update_states(
        &self,
        problem: &ContactProblem<'_>,
        lateral: &mut [Lateral],
        stops: &mut [Stop],
    ) -> bool {
        let mut changed = false;
        let limit = problem.lateral_impulse_max_n_s;
        for (k, state) in lateral.iter_mut().enumerate() {
            let (impulse, velocity) = (self.impulse[k], self.velocity[k]);
            let next = match *state {
                // The stick would need more than friction can give: slide away from the push.
                Lateral::Stick if impulse.abs() > limit * (1.0 + SLACK) => Lateral::Slide {
                    direction: -impulse.signum(),
                },
                // Full friction has stopped or reversed the slide: the module sticks again.
                Lateral::Slide { direction } if direction * velocity <= 0.0 => Lateral::Stick,
                same => same,
            };
            changed |= next != *state;
            *state = next;
        }
        for (j, state) in stops.iter_mut().enumerate() {
            let row = self.lateral_rows + j;
            let (impulse, velocity) = (self.impulse[row], self.velocity[row]);
            let next = match *state {
                Stop::Upper if impulse > 0.0 => Stop::Free,
                Stop::Lower if impulse < 0.0 => Stop::Free,
                Stop::Free if velocity > problem.upper_rate_rad_s[j] + SLACK => Stop::Upper,
                Stop::Free if velocity < problem.lower_rate_rad_s[j] - SLACK => Stop::Lower,
                same => same,
            };
            changed |= next != *state;
            *state = next;
        }
        changed
    }

    /// Projected Gauss-Seidel from the current impulses; returns the sweeps used.
    fn gauss_seidel(&mut self, problem: &ContactProblem<'_>) -> usize {
        let d = problem.delassus;
        let m = self.impulse.len();
        let limit = problem.lateral_impulse_max_n_s;
        let mut sweeps = 0;
        while sweeps < GAUSS_SEIDEL_SWEEPS {
            sweeps += 1;
            let mut largest_change: f64 = 0.0;
            for i in 0..m {
                let diagonal = d[(i, i)].max(f64::MIN_POSITIVE);
                let mut velocity = problem.free_velocity[i];
                for j in 0..m {
                    velocity += d[(i, j)] * self.impulse[j];
                }
                let old = self.impulse[i];
                let with_target = |target: f64| old + (target - velocity) / diagonal;
                let new = if i < self.lateral_rows {
                    with_target(0.0).clamp(-limit, limit)
                } else {
                    let j = i - self.lateral_rows;
                    let without = velocity - diagonal * old;
                    if without > problem.upper_rate_rad_s[j] {
                        with_target(problem.upper_rate_rad_s[j])
                    } else if without < problem.lower_rate_rad_s[j] {
                        with_target(problem.lower_rate_rad_s[j])
                    } else {
                        0.0
                    }
                };
                largest_change = largest_change.max((new - old).abs() * diagonal.sqrt());
                self.impulse[i] = new;
            }
            if largest_change < 1e-14 {
                break;
            }
        }
        self.velocity.copy_from(problem.free_velocity);
        self.velocity.gemv(1.0, d, &self.impulse, 1.0);
        sweeps
    }

    /// States consistent with the current impulses (after Gauss-Seidel), for the next warm start.
    fn states_from_impulses(
        &self,
        problem: &ContactProblem<'_>,
        lateral: &mut [Lateral],
        stops: &mut [Stop],
    ) {
        let limit = problem.lateral_impulse_max_n_s;
        for (k, state) in lateral.iter_mut().enumerate() {
            let impulse = self.impulse[k];
            *state = if impulse.abs() >= limit * (1.0 - 1e-9) {
                Lateral::Slide {
                    direction: -impulse.signum(),
                }
            } else {
                Lateral::Stick
            };
        }
        for (j, state) in stops.iter_mut().enumerate() {
            let impulse = self.impulse[self.lateral_rows + j];
            *state = if impulse < 0.0 {
                Stop::Upper
            } else if impulse > 0.0 {
                Stop::Lower
            } else {
                Stop::Free
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solve(
        d: &DMatrix<f64>,
        free: &DVector<f64>,
        limit: f64,
        upper: &[f64],
        lower: &[f64],
        lateral: &mut [Lateral],
        stops: &mut [Stop],
    ) -> (DVector<f64>, DVector<f64>) {
        let mut solver = ContactSolver::new(lateral.len(), stops.len());
        let problem = ContactProblem {
            delassus: d,
            free_velocity: free,
            lateral_impulse_max_n_s: limit,
            upper_rate_rad_s: upper,
            lower_rate_rad_s: lower,
        };
        solver.solve(&problem, lateral, stops).expect("solvable");
        (solver.impulse().clone(), solver.velocity().clone())
    }

    #[test]
    fn a_push_within_friction_sticks() {
        // One module, D = 2 (1/kg), sliding at 0.1 m/s without contact: lambda = -0.05 N s stops
        // it, within the 0.09 N s limit.
        let d = DMatrix::from_element(1, 1, 2.0);
        let free = DVector::from_element(1, 0.1);
        let mut lateral = [Lateral::Stick];
        let (impulse, velocity) = solve(&d, &free, 0.09, &[], &[], &mut lateral, &mut []);
        assert!((impulse[0] + 0.05).abs() < 1e-9 && velocity[0].abs() < 1e-9);
        assert_eq!(lateral, [Lateral::Stick]);
    }

    #[test]
    fn a_push_beyond_friction_slides_with_full_friction() {
        // Free velocity 0.3 m/s needs -0.15 N s, beyond 0.09: the module slides left (+) at
        // 0.3 - 2 * 0.09 = 0.12 m/s with friction -0.09 N s.
        let d = DMatrix::from_element(1, 1, 2.0);
        let free = DVector::from_element(1, 0.3);
        let mut lateral = [Lateral::Stick];
        let (impulse, velocity) = solve(&d, &free, 0.09, &[], &[], &mut lateral, &mut []);
        assert!((impulse[0] + 0.09).abs() < 1e-12 && (velocity[0] - 0.12).abs() < 1e-12);
        assert_eq!(lateral, [Lateral::Slide { direction: 1.0 }]);
    }

    #[test]
    fn a_slide_that_friction_stops_sticks_again() {
        // Sliding left, but now the free velocity is only 0.05 m/s: full friction would reverse
        // it (0.05 - 0.18 < 0), so the module sticks with -0.025 N s.
        let d = DMatrix::from_element(1, 1, 2.0);
        let free = DVector::from_element(1, 0.05);
        let mut lateral = [Lateral::Slide { direction: 1.0 }];
        let (impulse, velocity) = solve(&d, &free, 0.09, &[], &[], &mut lateral, &mut []);
        assert_eq!(lateral, [Lateral::Stick]);
        assert!((impulse[0] + 0.025).abs() < 1e-9 && velocity[0].abs() < 1e-9);
    }

    #[test]
    fn a_stop_engages_pushes_only_and_releases() {
        // A joint heading into its upper stop at 2 rad/s when only 0.5 rad/s is left: the stop
        // takes it to exactly 0.5 with a pushing (negative) impulse of -(2 - 0.5) / 4.
        let d = DMatrix::from_element(1, 1, 4.0);
        let mut stops = [Stop::Free];
        let (impulse, velocity) = solve(
            &d,
            &DVector::from_element(1, 2.0),
            1.0,
            &[0.5],
            &[-10.0],
            &mut [],
            &mut stops,
        );
        assert_eq!(stops, [Stop::Upper]);
        assert!((velocity[0] - 0.5).abs() < 1e-9 && (impulse[0] + 0.375).abs() < 1e-9);
        // Next step the joint moves away from the stop: the stop would have to pull, so it lets go.
        let (impulse, velocity) = solve(
            &d,
            &DVector::from_element(1, -1.0),
            1.0,
            &[0.0],
            &[-10.0],
            &mut [],
            &mut stops,
        );
        assert_eq!(stops, [Stop::Free]);
        assert!(impulse[0] == 0.0 && velocity[0] == -1.0);
    }

    #[test]
    fn coupled_rows_settle_to_a_consistent_state() {
        // Two coupled lateral rows and a joint row; check every row's conditions at the answer.
        let d = DMatrix::from_row_slice(3, 3, &[2.0, 1.2, 0.5, 1.2, 2.5, -0.7, 0.5, -0.7, 3.0]);
        let free = DVector::from_vec(vec![0.4, -0.1, 1.5]);
        let (limit, upper, lower) = (0.1, [0.2], [-5.0]);
        let mut lateral = [Lateral::Stick, Lateral::Stick];
        let mut stops = [Stop::Free];
        let (impulse, velocity) = solve(&d, &free, limit, &upper, &lower, &mut lateral, &mut stops);
        for k in 0..2 {
            match lateral[k] {
                Lateral::Stick => {
                    assert!(velocity[k].abs() < 1e-9 && impulse[k].abs() <= limit + 1e-12)
                }
                Lateral::Slide { direction } => {
                    assert!(
                        (impulse[k] + direction * limit).abs() < 1e-12
                            && direction * velocity[k] > 0.0
                    )
                }
            }
        }
        assert!(velocity[2] <= upper[0] + 1e-9 && impulse[2] <= 0.0);
    }

    #[test]
    fn gauss_seidel_agrees_with_the_active_set_answer() {
        let d = DMatrix::from_row_slice(3, 3, &[2.0, 1.2, 0.5, 1.2, 2.5, -0.7, 0.5, -0.7, 3.0]);
        let free = DVector::from_vec(vec![0.4, -0.1, 1.5]);
        let problem = ContactProblem {
            delassus: &d,
            free_velocity: &free,
            lateral_impulse_max_n_s: 0.1,
            upper_rate_rad_s: &[0.2],
            lower_rate_rad_s: &[-5.0],
        };
        let mut exact = ContactSolver::new(2, 1);
        exact
            .solve(&problem, &mut [Lateral::Stick; 2], &mut [Stop::Free])
            .expect("solvable");
        let mut iterative = ContactSolver::new(2, 1);
        iterative.gauss_seidel(&problem);
        assert!((exact.impulse() - iterative.impulse()).norm() < 1e-9);
    }
}
