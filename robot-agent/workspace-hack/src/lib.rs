//! The workspace's feature unification (`cargo hakari`): every member depends on this crate,
//! which asks for each shared dependency with the union of the features the whole workspace
//! uses, so `cargo build -p robot-agent` (or `-p server`) builds the dependencies exactly as
//! the workspace build does and reuses them instead of rebuilding zenoh with other features.
//! Regenerate after changing a dependency: `cargo hakari generate && cargo hakari manage-deps`
//! (`cargo install cargo-hakari`); `cargo hakari verify` checks it.
