//! `robot-agent`: the MSMR robot agent binary.

fn main() {}
