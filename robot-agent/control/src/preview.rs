//! Where the chain will go: every module's path over the next seconds if a command is held,
//! from a robot's current state, with the agent's controller (law, shaping, limits) and the
//! simulator's kinematic plant. An operator on a hull with weld seams and anodes sees the rear
//! modules cut a corner before they do.
//!
//! Pure: no I/O, no clock; the caller supplies the state, the robot's parameters and the
//! command (validated).

use crate::controller::{Controller, Strategy};
use crate::kinematics::Twist;
use crate::params::Params;
use crate::plant::kinematic::{self, Followers, Placement};
use nalgebra::{Isometry2, Translation2, UnitComplex};

/// The longest horizon a preview computes, s.
pub const MAX_HORIZON_S: f64 = 10.0;
/// Most samples a preview returns per module.
pub const MAX_SAMPLES: usize = 500;

/// Where a chain starts: each module's centre and heading, front first, and the front's speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModulePose {
    /// Centre, m (world frame).
    pub x: f64,
    /// Centre, m (world frame).
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
}

/// Why a preview cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreviewError {
    /// The state has no modules, or fewer than the robot's parameters say.
    #[error("the state has {got} modules, the robot {expected}")]
    Modules {
        /// The robot's.
        expected: usize,
        /// The state's.
        got: usize,
    },
    /// A number that must be finite (and a horizon or sample period that must be positive).
    #[error("{0} must be finite and positive")]
    NotFinite(&'static str),
    /// The robot's parameters cannot be driven (a module count out of range).
    #[error("{0}")]
    Params(String),
}

impl From<crate::params::ParamsError> for PreviewError {
    fn from(e: crate::params::ParamsError) -> Self {
        Self::Params(e.to_string())
    }
}

/// Control ticks between two samples of a [`preview`] asked for `sample_s` over `horizon_s`:
/// the nearest whole number of ticks (at least one), and few enough for [`MAX_SAMPLES`].
fn sample_ticks(params: &Params, horizon_s: f64, sample_s: f64) -> usize {
    let dt = params.control_period_s();
    let sample_s = sample_s.max(horizon_s.min(MAX_HORIZON_S) / MAX_SAMPLES as f64);
    ((sample_s / dt).round() as usize).max(1)
}

/// The time between two samples a [`preview`] asked for `sample_s` over `horizon_s` gives,
/// s: a whole number of control periods (at 15 Hz, 0.1 s asked is 0.133 s).
pub fn sample_period_s(params: &Params, horizon_s: f64, sample_s: f64) -> f64 {
    sample_ticks(params, horizon_s, sample_s) as f64 * params.control_period_s()
}

/// Every module's centre every `sample_s` over `horizon_s` (at most [`MAX_HORIZON_S`] and
/// [`MAX_SAMPLES`] samples), starting at `start` with the front moving at `v_m_s`, while
/// `cmd` is held: one list of `(x, y)` per module, front first, the start included.
pub fn preview(
    params: &Params,
    strategy: Strategy,
    start: &[ModulePose],
    v_m_s: f64,
    cmd: Twist,
    horizon_s: f64,
    sample_s: f64,
) -> Result<Vec<Vec<(f64, f64)>>, PreviewError> {
    let n = params.modules;
    if start.len() != n || n < 2 {
        return Err(PreviewError::Modules {
            expected: n,
            got: start.len(),
        });
    }
    let finite = |x: f64| x.is_finite();
    if !(finite(horizon_s) && horizon_s > 0.0) {
        return Err(PreviewError::NotFinite("horizon_s"));
    }
    if !(finite(sample_s) && sample_s > 0.0) {
        return Err(PreviewError::NotFinite("sample_s"));
    }
    if !(finite(v_m_s) && finite(cmd.v_m_s) && finite(cmd.omega_rad_s)) {
        return Err(PreviewError::NotFinite("the speeds"));
    }
    if start
        .iter()
        .any(|m| !(finite(m.x) && finite(m.y) && finite(m.theta)))
    {
        return Err(PreviewError::NotFinite("the poses"));
    }
    let horizon_s = horizon_s.min(MAX_HORIZON_S);
    let headings: Vec<f64> = start[..n].iter().map(|m| m.theta).collect();
    let mut plant = kinematic::boxed_at(
        params,
        Followers::Steered,
        v_m_s,
        None,
        Some(Placement {
            front_m: (start[0].x, start[0].y),
            headings_rad: &headings,
        }),
    );
    let front = Isometry2::from_parts(
        Translation2::new(start[0].x, start[0].y),
        UnitComplex::new(start[0].theta),
    );
    let mut controller = Controller::new(params, strategy, front, v_m_s)?;
    let dt = params.control_period_s();
    let mut paths: Vec<Vec<(f64, f64)>> = start[..n].iter().map(|m| vec![(m.x, m.y)]).collect();
    let steps = (horizon_s / dt).round() as usize;
    let every = sample_ticks(params, horizon_s, sample_s);
    for step in 1..=steps {
        let output = controller.step(cmd, plant.reading(), dt);
        let wheels = output.wheels;
        // The plant refuses only non-finite setpoints, which the controller never makes.
        if plant.step(&wheels[..n], dt).is_err() {
            break;
        }
        if step % every == 0
            && let Some(truth) = plant.truth()
        {
            for (path, pose) in paths.iter_mut().zip(&truth.poses) {
                path.push((pose.translation.x, pose.translation.y));
            }
        }
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(params: &Params) -> Vec<ModulePose> {
        let spacing = params.geometry.d1_m + params.geometry.d2_m;
        (0..params.modules)
            .map(|k| ModulePose {
                x: -spacing * k as f64,
                y: 0.0,
                theta: 0.0,
            })
            .collect()
    }

    #[test]
    fn a_held_turn_curves_every_module_left_and_the_rear_cuts_inside() {
        let params = Params::default();
        let strategy = Strategy {
            shaping: true,
            ..Strategy::default()
        };
        let paths = preview(
            &params,
            strategy,
            &straight(&params),
            0.08,
            Twist::new(0.08, 0.2),
            3.0,
            0.1,
        )
        .expect("preview");
        assert_eq!(paths.len(), params.modules);
        assert_eq!(paths[0].len(), 31, "the start and 30 samples");
        let front_end = paths[0].last().copied().expect("front");
        // 3 s at 8 cm/s: about 0.24 m along, turning left.
        assert!(front_end.0 > 0.15 && front_end.0 < 0.25, "{front_end:?}");
        assert!(front_end.1 > 0.005, "the front turns left: {front_end:?}");
        let rear_end = paths[1].last().copied().expect("rear");
        assert!(rear_end.1 > 0.0, "the rear follows left: {rear_end:?}");
    }

    #[test]
    fn the_sample_period_is_a_whole_number_of_control_periods() {
        let at = |control_hz| Params {
            control_hz,
            ..Params::default()
        };
        assert!((sample_period_s(&at(100.0), 3.0, 0.1) - 0.1).abs() < 1e-12);
        assert!((sample_period_s(&at(15.0), 3.0, 0.1) - 2.0 / 15.0).abs() < 1e-12);
        // And what the preview gives: a point per sample period, the start included.
        let params = at(15.0);
        let start = straight(&params);
        let paths = preview(
            &params,
            Strategy::default(),
            &start,
            0.0,
            Twist::new(0.05, 0.0),
            3.0,
            0.1,
        )
        .expect("a preview");
        let period = sample_period_s(&params, 3.0, 0.1);
        assert_eq!(paths[0].len(), 1 + (3.0 / period).floor() as usize);
    }

    #[test]
    fn bad_input_is_refused_and_a_long_horizon_is_bounded() {
        let params = Params::default();
        let start = straight(&params);
        let go = Twist::new(0.05, 0.0);
        let s = Strategy::default();
        assert!(preview(&params, s, &start[..1], 0.0, go, 3.0, 0.1).is_err());
        // A state of more modules than the description: another chain, no preview of its front.
        let longer = [start.as_slice(), &start[..1]].concat();
        assert!(preview(&params, s, &longer, 0.0, go, 3.0, 0.1).is_err());
        assert!(preview(&params, s, &start, 0.0, go, f64::NAN, 0.1).is_err());
        assert!(preview(&params, s, &start, 0.0, go, 3.0, 0.0).is_err());
        assert!(
            preview(
                &params,
                s,
                &start,
                0.0,
                Twist::new(f64::INFINITY, 0.0),
                3.0,
                0.1
            )
            .is_err()
        );
        let long = preview(&params, s, &start, 0.0, go, 1e9, 1e-6).expect("bounded");
        assert!(long[0].len() <= MAX_SAMPLES + 1, "{}", long[0].len());
    }
}
