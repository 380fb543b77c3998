//! The MSMR server: teleop relay, HTTP command API, fleet registry and session logs.
//!
//! Nothing is built here yet; the server issue fills this crate. It is a workspace member now so
//! that the layout of the house is visible from the first commit.
