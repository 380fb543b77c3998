//! The leader-follower control core of a multi-segment crawler, and the plants it is designed
//! and tested against. Equation numbers refer to `docs/paper.md`.
//!
//! Nothing here reads a clock, touches the network, spawns or allocates per step: every
//! function takes its state, its parameters and `dt`, and returns what it decided. The crate
//! builds without tokio or Zenoh, so anything that must compute what a robot will do (the
//! server's path preview and command clamp) can depend on it alone.
//!
//! Map:
//! - [`params`]: Table 1, gains and limits, loadable from TOML.
//! - The core: [`kinematics`], [`desired`] (the joint angle to hold, Eq. 8-10), [`pid`]
//!   (Eq. 11-13), [`follower`] (the laws, Eq. 14-15), [`shaping`] (command limits, Eq. 16),
//!   [`odometry`], [`path`], and the [`controller`] that strings them together for a chain.
//! - [`plant`]: the [`plant::Drive`] trait and the simulated plants behind it (kinematic, and
//!   dynamic with motors, traction and magnets).
//! - [`preview`]: where the chain will go under a held command, from a robot's state.

pub mod controller;
pub mod desired;
pub mod follower;
pub mod kinematics;
pub mod odometry;
pub mod params;
pub mod path;
pub mod pid;
pub mod plant;
pub mod preview;
pub mod shaping;

/// A choice from its name as TOML and JSON spell it (the enum's serde names and aliases), for
/// the `FromStr` of flags; the error names what was asked for and what is expected.
fn parse_name<T: serde::de::DeserializeOwned>(
    name: &str,
    what: &str,
    expected: &str,
) -> Result<T, String> {
    use serde::de::value::{Error, StrDeserializer};
    T::deserialize(StrDeserializer::<Error>::new(name))
        .map_err(|_| format!("unknown {what} `{name}` (expected {expected})"))
}

#[cfg(test)]
mod tests {
    use crate::desired::DesiredModel;
    use crate::follower::{AntiWindup, Law};

    #[test]
    fn choices_parse_by_their_serde_names_and_refuse_the_rest_by_name() {
        assert_eq!("feedforward".parse::<Law>(), Ok(Law::Feedforward));
        assert_eq!("ff".parse::<Law>(), Ok(Law::Feedforward));
        assert_eq!("exact".parse::<DesiredModel>(), Ok(DesiredModel::Exact));
        assert_eq!("tracking".parse::<AntiWindup>(), Ok(AntiWindup::Tracking));
        assert_eq!(
            "Paper".parse::<Law>(),
            Err("unknown law `Paper` (expected paper, feedforward or path)".to_owned())
        );
        assert!("".parse::<AntiWindup>().is_err());
    }
}
