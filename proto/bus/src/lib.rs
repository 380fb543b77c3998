//! The Zenoh plumbing that `robot-agent` and `msmr-server` share, and nothing else, so that
//! neither binary needs the other's crate for it:
//! - [`settings`]: how a process joins the network (`[zenoh]` in TOML, `--listen`/`--connect`/
//!   `--zenoh-config`/`--multicast` flags);
//! - [`session`]: the settings turned into a Zenoh configuration (closed by default) and a
//!   session;
//! - [`inbox`]: non-blocking, drop-oldest hand-offs from Zenoh subscribers to tasks;
//! - [`shutdown`]: the signals that end a binary cleanly.
//!
//! The shared clock is `proto::clock`, which needs no Zenoh.

pub mod inbox;
pub mod session;
pub mod settings;
pub mod shutdown;

pub use session::{BusError, describe, open, zenoh_config};
pub use settings::{ZenohFlags, ZenohSettings};
