//! End-to-end tests of MSMR live in `tests/`: each one starts real binaries of the workspace and
//! talks to them over real sockets and files. This library holds nothing but shared helpers.
