//! Benchmarks of the control step and the plants (filled in with the control core).
fn main() {}
