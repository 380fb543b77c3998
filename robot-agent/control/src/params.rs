//! Robot parameters: geometry, bodies, motors, contact, gains and limits (Table 1 by default).
//!
//! Every quantity carries its unit in its name. [`Params::default`] is the paper's robot
//! (Table 1) with the simulation gains of Section 3 and a 100 Hz control rate; a TOML file may
//! override any field (`deny_unknown_fields`, so a misspelt key is an error, not a silent default).

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The most modules a chain may have. Fixed so that the control step can live in
/// preallocated storage; raise it if a longer crawler is ever built.
pub const MAX_MODULES: usize = 8;

/// The smallest yaw-joint range a chain may have, rad: the joint guard keeps a margin off the
/// stop, and a range within it would turn the guard around.
pub const JOINT_MAX_MIN_RAD: f64 = 0.1;

/// The longest command silence the watchdog may be set to wait, ms.
pub const WATCHDOG_MS_MAX: u64 = 5_000;

/// The fewest modules a chain has: one joint.
pub const MIN_MODULES: usize = 2;

/// Whether a chain of `modules` is one this crate drives (`MIN_MODULES..=MAX_MODULES`): the
/// one rule for module counts, in the parameters, the controller, the serial protocol and the
/// driver.
pub const fn module_count_ok(modules: usize) -> bool {
    modules >= MIN_MODULES && modules <= MAX_MODULES
}

/// [`module_count_ok`] as the error a parameter check returns.
pub fn check_module_count(modules: usize) -> Result<(), ParamsError> {
    if module_count_ok(modules) {
        Ok(())
    } else {
        Err(ParamsError::Invalid {
            field: "modules",
            reason: "must be 2..=8",
        })
    }
}

/// Hitch and wheel geometry, the same for every module and joint of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Geometry {
    /// Distance from a module's centre back to the yaw joint that trails it, m (Table 1 `d1`).
    pub d1_m: f64,
    /// Distance from a yaw joint back to the centre of the module that trails it, m (Table 1 `d2`).
    pub d2_m: f64,
    /// Track width: distance between a module's right and left wheels, m (Table 1 `w`).
    pub width_m: f64,
    /// Wheel radius, m (Table 1 `r_w`).
    pub wheel_radius_m: f64,
}

impl Geometry {
    /// The prototype's geometry (Table 1).
    pub const TABLE_1: Self = Self {
        d1_m: 0.1303,
        d2_m: 0.1278,
        width_m: 0.2692,
        wheel_radius_m: 0.0508,
    };
}

impl Default for Geometry {
    fn default() -> Self {
        Self::TABLE_1
    }
}

/// Rigid-body properties of the modules.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Body {
    /// Mass of each module, kg.
    pub mass_kg: f64,
    /// Yaw inertia of the front module about its centre, kg m^2.
    pub front_inertia_kg_m2: f64,
    /// Yaw inertia of every other module about its centre, kg m^2.
    pub rear_inertia_kg_m2: f64,
}

impl Default for Body {
    fn default() -> Self {
        Self {
            mass_kg: 2.5,
            front_inertia_kg_m2: 0.0252,
            rear_inertia_kg_m2: 0.0249,
        }
    }
}

/// A drive motor with its gearbox, its supply, and the speed loop of the motor controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Motor {
    /// Gearbox ratio N (motor turns per wheel turn).
    pub gear_ratio: f64,
    /// Torque constant K_T, N m / A.
    pub torque_constant_n_m_a: f64,
    /// Back-EMF constant K_V, V s / rad.
    pub back_emf_v_s_rad: f64,
    /// Winding inductance L, H.
    pub inductance_h: f64,
    /// Winding resistance R, ohm.
    pub resistance_ohm: f64,
    /// Rotor inertia J, kg m^2 (reflected to the wheel as N^2 J).
    pub rotor_inertia_kg_m2: f64,
    /// Viscous friction b on the wheel side of the gearbox, N m s / rad (`docs/paper.md`, Errata).
    pub wheel_friction_n_m_s_rad: f64,
    /// Battery voltage, V; the driver cannot apply more than this to a motor.
    pub supply_v: f64,
    /// Time constant the motor controller's own speed loop is tuned for, s. The kinematic plants
    /// model the whole loop as a first-order lag with this time constant.
    pub speed_loop_time_constant_s: f64,
}

impl Default for Motor {
    fn default() -> Self {
        Self {
            gear_ratio: 128.0,
            torque_constant_n_m_a: 0.0208,
            back_emf_v_s_rad: 0.0208,
            inductance_h: 0.186e-3,
            resistance_ohm: 1.53,
            rotor_inertia_kg_m2: 1.47e-5,
            wheel_friction_n_m_s_rad: 0.01,
            supply_v: 14.8,
            speed_loop_time_constant_s: 0.030,
        }
    }
}

impl Motor {
    /// No-load wheel speed at the full supply voltage, rad/s: the steady state of
    /// `V = R i + N K_V w` and `N K_T i = b w`, that is `V / (N K_V + R b / (N K_T))`.
    pub fn no_load_wheel_speed_rad_s(&self) -> f64 {
        let n = self.gear_ratio;
        self.supply_v
            / (n * self.back_emf_v_s_rad
                + self.resistance_ohm * self.wheel_friction_n_m_s_rad
                    / (n * self.torque_constant_n_m_a))
    }

    /// Rotor inertia seen at the wheel, kg m^2 (a gearbox reflects inertia by N^2).
    pub fn reflected_inertia_kg_m2(&self) -> f64 {
        self.gear_ratio * self.gear_ratio * self.rotor_inertia_kg_m2
    }
}

/// Wheel-surface contact of the magnetic wheels (used by the dynamic plant).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Contact {
    /// Sideways friction limit of one module, mu times its magnetic normal force, N.
    pub lateral_friction_limit_n: f64,
    /// Largest longitudinal traction one wheel can develop, N.
    pub wheel_traction_max_n: f64,
    /// Slope of traction against slip speed for small slip, N s / m.
    pub wheel_slip_stiffness_n_s_m: f64,
}

impl Default for Contact {
    fn default() -> Self {
        Self {
            lateral_friction_limit_n: 90.0,
            wheel_traction_max_n: 45.0,
            wheel_slip_stiffness_n_s_m: 4500.0,
        }
    }
}

/// PID gains of the follower law (Eq. 13). Default: the paper's simulation gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Proportional gain, (rad/s) per rad.
    pub kp: f64,
    /// Integral gain, (rad/s) per (rad s).
    pub ki: f64,
    /// Derivative gain, (rad/s) per (rad/s).
    pub kd: f64,
}

impl Gains {
    /// The gains the paper tuned in simulation: Kp = 1, Ki = 2, Kd = 0.5.
    pub const SIMULATION: Gains = Gains {
        kp: 1.0,
        ki: 2.0,
        kd: 0.5,
    };
    /// The gains the paper settled on with the prototype: Kp = 0.35, Ki = 5e-5, Kd = 0.
    pub const EXPERIMENTAL: Gains = Gains {
        kp: 0.35,
        ki: 5e-5,
        kd: 0.0,
    };

    /// Checks that every gain is finite and not negative.
    pub fn validate(&self) -> Result<(), ParamsError> {
        // The contract's rule (`proto::Gains`), so that what a TOML file or `--gains` accepts is
        // what the `gains` key and the HTTP API accept.
        for (name, value) in [("kp", self.kp), ("ki", self.ki), ("kd", self.kd)] {
            if !value.is_finite() || value < 0.0 {
                return Err(ParamsError::Invalid {
                    field: name,
                    reason: "must be finite and >= 0",
                });
            }
            if value > proto::Gains::MAX {
                return Err(ParamsError::Invalid {
                    field: name,
                    reason: "must be <= 1000",
                });
            }
        }
        Ok(())
    }
}

impl Default for Gains {
    fn default() -> Self {
        Self::SIMULATION
    }
}

/// Command and actuator limits enforced by the shaping stage and the follower law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Largest forward speed command, m/s (the robot tops out near 0.28 m/s at 14.8 V).
    pub v_max_m_s: f64,
    /// Largest forward acceleration of the command, m/s^2.
    pub a_max_m_s2: f64,
    /// Yaw joint range, +/- rad (the paper's 45 degrees).
    pub joint_max_rad: f64,
    /// Share of the joint range the steady-state turn limit may use (Eq. 16 uses all of it);
    /// the rest is headroom for the transient overshoot at turn entry.
    pub turn_limit_share: f64,
    /// Largest rate of change of the turn-rate command, rad/s^2 (`omega_rate_max_rad_s3`, the
    /// old name, still loads).
    #[serde(alias = "omega_rate_max_rad_s3")]
    pub omega_rate_max_rad_s2: f64,
    /// Largest wheel speed command, rad/s (the no-load speed at 14.8 V is 5.55 rad/s).
    pub wheel_speed_max_rad_s: f64,
    /// Bound on the integral term of the PID, rad/s (anti-windup).
    pub integral_max_rad_s: f64,
    /// Bound on the follower's turn-rate command u, rad/s.
    pub follower_turn_rate_max_rad_s: f64,
    /// Silence on the command key after which the agent stops the robot, ms.
    pub watchdog_ms: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            v_max_m_s: 0.28,
            a_max_m_s2: 0.5,
            joint_max_rad: std::f64::consts::FRAC_PI_4,
            turn_limit_share: 0.8,
            omega_rate_max_rad_s2: 1.0,
            wheel_speed_max_rad_s: 5.5,
            integral_max_rad_s: 1.0,
            follower_turn_rate_max_rad_s: 2.0,
            watchdog_ms: 250,
        }
    }
}

/// Every parameter of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// Number of modules in the chain (2 for the paper's robot).
    pub modules: usize,
    /// Hitch and wheel geometry.
    pub geometry: Geometry,
    /// Masses and inertias.
    pub body: Body,
    /// Drive motors.
    pub motor: Motor,
    /// Wheel contact.
    pub contact: Contact,
    /// Follower PID gains.
    pub gains: Gains,
    /// Command limits.
    pub limits: Limits,
    /// Control loop rate, Hz.
    pub control_hz: f64,
}

/// The control rates a live loop (`robot-agent run`) accepts, Hz; also those the server's
/// preview believes of an agent's description.
pub const LIVE_CONTROL_HZ: std::ops::RangeInclusive<f64> = 10.0..=2000.0;

impl Default for Params {
    fn default() -> Self {
        Self {
            modules: 2,
            geometry: Geometry::default(),
            body: Body::default(),
            motor: Motor::default(),
            contact: Contact::default(),
            gains: Gains::default(),
            limits: Limits::default(),
            control_hz: 100.0,
        }
    }
}

/// A parameter set that cannot describe a real robot, or a file that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// A field is out of its physical range.
    #[error("parameter `{field}` is invalid: {reason}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The TOML file could not be read.
    #[error("cannot read parameter file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML file is malformed or has unknown keys.
    #[error("cannot parse parameter file {path}: {source}")]
    Toml {
        /// The file.
        path: String,
        /// The parse error.
        source: toml::de::Error,
    },
}

impl Params {
    /// Parses parameters from TOML text; fields left out keep their defaults.
    pub fn from_toml_str(text: &str) -> Result<Self, toml::de::Error> {
        toml::from_str(text)
    }

    /// Reads and validates a TOML parameter file.
    pub fn load(path: &Path) -> Result<Self, ParamsError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Io {
            path: shown.clone(),
            source,
        })?;
        let params = Self::from_toml_str(&text).map_err(|source| ParamsError::Toml {
            path: shown,
            source,
        })?;
        params.validate()?;
        Ok(params)
    }

    /// Control period, s.
    pub fn control_period_s(&self) -> f64 {
        1.0 / self.control_hz
    }

    /// Checks every field that could make the control law or a plant meaningless.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ParamsError::Invalid {
                    field,
                    reason: "must be finite and > 0",
                })
            }
        };
        check_module_count(self.modules)?;
        let g = &self.geometry;
        positive("geometry.d1_m", g.d1_m)?;
        positive("geometry.d2_m", g.d2_m)?;
        positive("geometry.width_m", g.width_m)?;
        positive("geometry.wheel_radius_m", g.wheel_radius_m)?;
        positive("body.mass_kg", self.body.mass_kg)?;
        positive("body.front_inertia_kg_m2", self.body.front_inertia_kg_m2)?;
        positive("body.rear_inertia_kg_m2", self.body.rear_inertia_kg_m2)?;
        let m = &self.motor;
        positive("motor.gear_ratio", m.gear_ratio)?;
        positive("motor.torque_constant_n_m_a", m.torque_constant_n_m_a)?;
        positive("motor.back_emf_v_s_rad", m.back_emf_v_s_rad)?;
        positive("motor.inductance_h", m.inductance_h)?;
        positive("motor.resistance_ohm", m.resistance_ohm)?;
        positive("motor.rotor_inertia_kg_m2", m.rotor_inertia_kg_m2)?;
        positive("motor.wheel_friction_n_m_s_rad", m.wheel_friction_n_m_s_rad)?;
        positive("motor.supply_v", m.supply_v)?;
        positive(
            "motor.speed_loop_time_constant_s",
            m.speed_loop_time_constant_s,
        )?;
        positive(
            "contact.lateral_friction_limit_n",
            self.contact.lateral_friction_limit_n,
        )?;
        positive(
            "contact.wheel_traction_max_n",
            self.contact.wheel_traction_max_n,
        )?;
        positive(
            "contact.wheel_slip_stiffness_n_s_m",
            self.contact.wheel_slip_stiffness_n_s_m,
        )?;
        self.gains.validate()?;
        let l = &self.limits;
        positive("limits.v_max_m_s", l.v_max_m_s)?;
        positive("limits.a_max_m_s2", l.a_max_m_s2)?;
        positive("limits.joint_max_rad", l.joint_max_rad)?;
        if l.joint_max_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(ParamsError::Invalid {
                field: "limits.joint_max_rad",
                reason: "must be below pi/2",
            });
        }
        if l.joint_max_rad < JOINT_MAX_MIN_RAD {
            return Err(ParamsError::Invalid {
                field: "limits.joint_max_rad",
                reason: "must be at least 0.1 rad (the joint guard keeps 0.03 rad off the stop: \
                         below that it would push the joint toward it)",
            });
        }
        positive("limits.turn_limit_share", l.turn_limit_share)?;
        if l.turn_limit_share > 1.0 {
            return Err(ParamsError::Invalid {
                field: "limits.turn_limit_share",
                reason: "must be <= 1",
            });
        }
        positive("limits.omega_rate_max_rad_s2", l.omega_rate_max_rad_s2)?;
        positive("limits.wheel_speed_max_rad_s", l.wheel_speed_max_rad_s)?;
        positive("limits.integral_max_rad_s", l.integral_max_rad_s)?;
        positive(
            "limits.follower_turn_rate_max_rad_s",
            l.follower_turn_rate_max_rad_s,
        )?;
        if !(1..=WATCHDOG_MS_MAX).contains(&l.watchdog_ms) {
            return Err(ParamsError::Invalid {
                field: "limits.watchdog_ms",
                reason: "must be within 1..=5000 (a longer silence is no watchdog at all)",
            });
        }
        positive("control_hz", self.control_hz)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table_1_and_valid() {
        let p = Params::default();
        assert_eq!(p.geometry.d1_m, 0.1303);
        assert_eq!(p.motor.gear_ratio, 128.0);
        assert_eq!(p.gains, Gains::SIMULATION);
        assert_eq!(p.control_hz, 100.0);
        p.validate().expect("defaults are valid");
    }

    #[test]
    fn toml_overrides_only_what_it_names() {
        assert!(
            Params::from_toml_str("[gains]\nkp = 1001.0\nki = 0.0\nkd = 0.0\n")
                .expect("parses")
                .validate()
                .is_err(),
            "gains over the contract's limit are refused here too"
        );
        let p = Params::from_toml_str("modules = 3\n[gains]\nkp = 0.35\nki = 5e-5\nkd = 0.0\n")
            .expect("valid toml");
        assert_eq!(p.modules, 3);
        assert_eq!(p.gains, Gains::EXPERIMENTAL);
        assert_eq!(p.geometry, Geometry::default());
    }

    #[test]
    fn the_old_name_of_the_turn_rate_rate_limit_still_loads() {
        for name in ["omega_rate_max_rad_s2", "omega_rate_max_rad_s3"] {
            let p = Params::from_toml_str(&format!("[limits]\n{name} = 0.5\n")).expect("valid");
            assert_eq!(p.limits.omega_rate_max_rad_s2, 0.5, "{name}");
        }
    }

    #[test]
    fn toml_with_unknown_key_is_refused() {
        assert!(Params::from_toml_str("[geometry]\nd3_m = 1.0\n").is_err());
    }

    #[test]
    fn negative_gain_is_refused() {
        let p = Params {
            gains: Gains {
                kp: -1.0,
                ki: 0.0,
                kd: 0.0,
            },
            ..Params::default()
        };
        assert!(matches!(
            p.validate(),
            Err(ParamsError::Invalid { field: "kp", .. })
        ));
    }

    #[test]
    fn a_joint_range_within_the_guard_margin_is_refused() {
        let with = |joint_max_rad| Params {
            limits: Limits {
                joint_max_rad,
                ..Limits::default()
            },
            ..Params::default()
        };
        assert!(matches!(
            with(0.02).validate(),
            Err(ParamsError::Invalid {
                field: "limits.joint_max_rad",
                ..
            })
        ));
        assert!(with(JOINT_MAX_MIN_RAD).validate().is_ok());
    }

    #[test]
    fn no_load_top_speed_is_about_30_cm_s() {
        // V / (N K_V + R b / (N K_T)) = 14.8 / (2.6624 + 0.0057466) = 5.547 rad/s at the wheel,
        // times r_w = 0.0508 m: 0.2818 m/s, the paper's "approximately 30 cm/s".
        let p = Params::default();
        let w = p.motor.no_load_wheel_speed_rad_s();
        assert!((w - 14.8 / (128.0 * 0.0208 + 1.53 * 0.01 / (128.0 * 0.0208))).abs() < 1e-12);
        let v = w * p.geometry.wheel_radius_m;
        assert!((0.27..0.30).contains(&v), "top speed {v} m/s");
    }
}
