//! The serial protocol (being written).
