//! End-to-end tests of MSMR live in `tests/`: each one starts real binaries of the workspace and
//! talks to them over real sockets and files. This library holds the helpers they share.

use std::path::{Path, PathBuf};

/// The workspace's root folder.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// Path of a workspace binary built into the same target folder as the running test (the
/// README's test command builds every binary first: `cargo build --workspace --bins`).
pub fn binary(name: &str) -> anyhow::Result<PathBuf> {
    // The test executable lives in `<target>/<profile>/deps/`; binaries in `<target>/<profile>/`.
    let exe = std::env::current_exe()?;
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .ok_or_else(|| anyhow::anyhow!("cannot find the target folder from {}", exe.display()))?;
    let path = profile_dir.join(name);
    anyhow::ensure!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --workspace --bins)",
        path.display()
    );
    Ok(path)
}
