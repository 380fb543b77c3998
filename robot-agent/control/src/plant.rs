//! The [`Drive`] trait: what the control loop sees of a robot, simulated or real.
//!
//! A drive takes wheel-speed setpoints and returns sensor-shaped readings (wheel encoder
//! speeds, yaw-joint encoder angles, IMU yaw rates, currents, supply voltage), so the controller
//! cannot tell a simulated plant from the hardware. Simulated plants also expose their ground
//! truth for telemetry and metrics.
//!
//! The plants, and what each is for:
//! - [`kinematic`](kinematic::KinematicPlant) with steered followers: the model the paper's
//!   controller assumes. Wheels follow their setpoints through the motor speed loop's lag; the
//!   rear heading turns at the rate its own wheels set, and the rear slides sideways whenever
//!   that disagrees with the chain. For designing and comparing control laws.
//! - [`kinematic`](kinematic::KinematicPlant) with passive followers (`trailer`): no slip at all;
//!   the rear modules are towed trailers and their wheels do nothing. The baseline that shows
//!   what the controller adds.
//! - [`dynamic`]: rigid bodies, joint end stops, friction-limited lateral contact, slipping
//!   wheels, DC motors with their own speed loops and a saturating supply. For judging a law
//!   against physics it was not designed on: wheels that fight the chain slip or steer the front.

pub mod dynamic;
pub mod kinematic;

use crate::kinematics::{Twist, WheelPair};
use crate::params::Params;
use nalgebra::Isometry2;

/// What the sensors report, one entry per module (wheels, IMU) or joint (joint encoder).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reading {
    /// Wheel encoder speeds, rad/s, one pair per module.
    pub wheel_rad_s: Vec<WheelPair>,
    /// Yaw-joint encoder angles, rad, one per joint (`modules - 1`).
    pub joint_rad: Vec<f64>,
    /// IMU yaw rates, rad/s, one per module.
    pub yaw_rate_rad_s: Vec<f64>,
    /// Motor currents, A, one pair per module (zero where the plant has no motor model).
    pub motor_current_a: Vec<WheelPair>,
    /// Supply voltage, V.
    pub supply_v: f64,
    /// The robot's own emergency-stop input (a button on the robot, a safety relay) is
    /// asserted: its motors are off, and the loop latches an e-stop that only a release ends.
    /// Only a hardware drive sets it.
    pub estop_input: bool,
}

impl Reading {
    /// A zeroed reading for a chain of `modules` modules.
    pub fn zeroed(modules: usize) -> Self {
        Self {
            wheel_rad_s: vec![WheelPair::default(); modules],
            joint_rad: vec![0.0; modules.saturating_sub(1)],
            yaw_rate_rad_s: vec![0.0; modules],
            motor_current_a: vec![WheelPair::default(); modules],
            supply_v: 0.0,
            estop_input: false,
        }
    }
}

/// The simulated world's state, for telemetry and metrics (never fed to the controller).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Truth {
    /// Simulated time since the start, s.
    pub time_s: f64,
    /// Pose of every module's centre in the world frame.
    pub poses: Vec<Isometry2<f64>>,
    /// Body twist of every module (forward speed of its centre along its heading, turn rate).
    pub twists: Vec<Twist>,
    /// Sideways sliding speed of every module's centre, m/s, positive to the left.
    pub lateral_slip_m_s: Vec<f64>,
    /// Whether each joint rests on its end stop.
    pub joint_at_stop: Vec<bool>,
    /// Energy drawn from the battery since the start, J (`None` for plants without motors).
    pub battery_energy_j: Option<f64>,
}

impl Truth {
    /// A truth record for `modules` modules at rest at the origin.
    pub fn zeroed(modules: usize) -> Self {
        Self {
            time_s: 0.0,
            poses: vec![Isometry2::identity(); modules],
            twists: vec![Twist::default(); modules],
            lateral_slip_m_s: vec![0.0; modules],
            joint_at_stop: vec![false; modules.saturating_sub(1)],
            battery_energy_j: None,
        }
    }
}

/// A failure of the drive: the hardware link, or a setpoint the drive cannot take. Cheap to
/// clone (a fault that lasts is put in words once and handed out at every tick).
#[derive(Debug, Clone, thiserror::Error)]
pub enum DriveError {
    /// The number of setpoints does not match the number of modules.
    #[error("expected {expected} wheel setpoint pairs, got {got}")]
    SetpointCount {
        /// Modules of the drive.
        expected: usize,
        /// Setpoints given.
        got: usize,
    },
    /// A setpoint was NaN or infinite.
    #[error("wheel setpoint of module {module} is not finite")]
    NonFinite {
        /// The module.
        module: usize,
    },
    /// The link to the motor controller failed or went silent.
    #[error("drive link: {0}")]
    Link(std::sync::Arc<str>),
    /// A simulated plant could not take the step (a bad `dt_s`, a failed numerical solve).
    #[error("plant step: {0}")]
    Step(String),
}

/// A robot's drive: wheel setpoints in, sensor readings out.
pub trait Drive: Send {
    /// Number of modules in the chain.
    fn modules(&self) -> usize;

    /// Applies `setpoints` (wheel speeds, rad/s, one pair per module), held until the next
    /// call, and advances by `dt_s`: a simulated plant integrates `dt_s` of simulated time; the
    /// hardware driver sends the setpoints and collects the newest telemetry. On an error the
    /// setpoints were not applied, and the drive stops the wheels if it can (the hardware
    /// driver sends zeros): the caller must count them as commanded to zero.
    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError>;

    /// The newest sensor reading.
    fn reading(&self) -> &Reading;

    /// Ground truth, for simulated plants only.
    fn truth(&self) -> Option<&Truth> {
        None
    }
}

/// Which simulated plant to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantKind {
    /// Wheel-steered followers that slide sideways (the paper's model).
    Kinematic,
    /// Passive followers that roll without slip.
    Trailer,
    /// Rigid-body dynamics with motors and friction-limited contact.
    Dynamic,
}

impl std::str::FromStr for PlantKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "kinematic" => Ok(Self::Kinematic),
            "trailer" => Ok(Self::Trailer),
            "dynamic" => Ok(Self::Dynamic),
            other => Err(format!(
                "unknown plant `{other}` (expected kinematic, trailer or dynamic)"
            )),
        }
    }
}

/// Builds a simulated plant with the chain straight along +x, the front centre at the origin,
/// and every module already rolling at `speed_m_s` (steady straight motion).
pub fn build(kind: PlantKind, params: &Params, speed_m_s: f64) -> Box<dyn Drive> {
    build_with_step(kind, params, speed_m_s, None)
}

/// [`build`] with the plant's internal integration step overridden (for convergence checks).
pub fn build_with_step(
    kind: PlantKind,
    params: &Params,
    speed_m_s: f64,
    step_s: Option<f64>,
) -> Box<dyn Drive> {
    match kind {
        PlantKind::Kinematic => {
            kinematic::boxed(params, kinematic::Followers::Steered, speed_m_s, step_s)
        }
        PlantKind::Trailer => {
            kinematic::boxed(params, kinematic::Followers::Passive, speed_m_s, step_s)
        }
        PlantKind::Dynamic => Box::new(match step_s {
            Some(step) => dynamic::DynamicPlant::with_step(params, speed_m_s, step),
            None => dynamic::DynamicPlant::new(params, speed_m_s),
        }),
    }
}

/// Checks a setpoint slice against a drive's module count and for finite values.
pub fn check_setpoints(setpoints: &[WheelPair], modules: usize) -> Result<(), DriveError> {
    if setpoints.len() != modules {
        return Err(DriveError::SetpointCount {
            expected: modules,
            got: setpoints.len(),
        });
    }
    match setpoints
        .iter()
        .position(|w| !(w.right.is_finite() && w.left.is_finite()))
    {
        Some(module) => Err(DriveError::NonFinite { module }),
        None => Ok(()),
    }
}
