//! `robot-agent run`: one robot's control loop served over Zenoh until shutdown.

use crate::config::AgentConfig;
use crate::control::controller::Strategy;
use crate::control::shaping::ShapingLimits;
use crate::link::{self, LinkError, LinkStats};
use crate::plant::Drive;
use crate::runtime;
use proto::keys::{KeySpace, RobotId};
use proto::{Gains, Geometry, Limits, RobotInfo};
use tokio_util::sync::CancellationToken;
use tracing::Instrument;
use zenoh::Session;

/// Why the agent could not run.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The control thread could not start.
    #[error("cannot start the control thread: {0}")]
    Thread(#[from] std::io::Error),
    /// The Zenoh side failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// The contract's `RobotInfo` for a configuration.
pub fn robot_info(config: &AgentConfig, robot: &RobotId) -> RobotInfo {
    let p = &config.robot;
    let shaping = ShapingLimits::from_params(p);
    RobotInfo {
        robot: robot.clone(),
        modules: p.modules,
        geometry: Geometry {
            d1: p.geometry.d1_m,
            d2: p.geometry.d2_m,
            w: p.geometry.width_m,
            r_w: p.geometry.wheel_radius_m,
        },
        gains: Gains {
            kp: p.gains.kp,
            ki: p.gains.ki,
            kd: p.gains.kd,
        },
        limits: Limits {
            v_max: p.limits.v_max_m_s,
            joint_max: p.limits.joint_max_rad,
            watchdog_ms: p.limits.watchdog_ms,
            curvature_max: Some(shaping.curvature_max_per_m),
            wheel_speed_max: Some(shaping.wheel_speed_max_rad_s),
        },
        control_hz: p.control_hz,
        state_hz: config.state_hz,
        version: env!("CARGO_PKG_VERSION").to_string(),
    }
}

/// Runs one robot on an open session until `shutdown` fires; the wheels are commanded to zero
/// before it returns.
pub async fn run_on(
    session: &Session,
    config: &AgentConfig,
    drive: Box<dyn Drive>,
    shutdown: CancellationToken,
) -> Result<LinkStats, AgentError> {
    config.validate()?;
    let robot = RobotId::new(&config.robot_id)
        .map_err(|e| crate::config::ConfigError::Invalid(format!("robot_id: {e}")))?;
    let keys = KeySpace::new(&config.prefix)
        .map_err(|e| crate::config::ConfigError::Invalid(format!("prefix: {e}")))?;
    let strategy = Strategy {
        law: config.law,
        desired: config.desired,
        shaping: true,
        anti_windup: config.anti_windup,
    };
    let control = runtime::spawn(&config.robot, strategy, drive)?;
    let info = robot_info(config, &robot);
    // Every log line of this robot's link carries its id.
    let span = tracing::info_span!("robot", robot = %robot);
    Ok(link::serve(
        session,
        &keys,
        &robot,
        control,
        info,
        config.state_hz,
        shutdown,
    )
    .instrument(span)
    .await?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_from_the_reported_info_clamp_as_the_agent_does() {
        let config = crate::config::AgentConfig::default();
        let robot = proto::RobotId::new("r").expect("id");
        let mut info = robot_info(&config, &robot);
        let own = crate::control::shaping::ShapingLimits::from_params(&config.robot);
        let reported = crate::control::shaping::ShapingLimits::from_info(&info);
        for (v, omega) in [(0.1, 2.0), (-0.5, -3.0), (0.28, 0.5), (0.02, -0.01)] {
            assert_eq!(
                crate::control::shaping::clamp_only(
                    crate::control::kinematics::Twist::new(v, omega),
                    &own
                ),
                crate::control::shaping::clamp_only(
                    crate::control::kinematics::Twist::new(v, omega),
                    &reported
                )
            );
        }
        // An agent that reports neither optional limit: the full joint range, no wheel budget,
        // so the clamp is looser than the agent's but still bounded.
        info.limits.curvature_max = None;
        info.limits.wheel_speed_max = None;
        let old = crate::control::shaping::ShapingLimits::from_info(&info);
        let loose = crate::control::shaping::clamp_only(
            crate::control::kinematics::Twist::new(0.1, 9.0),
            &old,
        );
        assert!(
            loose.omega_rad_s
                > crate::control::shaping::clamp_only(
                    crate::control::kinematics::Twist::new(0.1, 9.0),
                    &own
                )
                .omega_rad_s
        );
        assert!(loose.omega_rad_s < 9.0);
    }
}
