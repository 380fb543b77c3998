//! Builds the operator's web page (`web-ui/`, with npm) into `$OUT_DIR/web-ui`, which the
//! server embeds (`src/web.rs`). Runs again only when the page's sources change.
//!
//! Without Node.js (or with `MSMR_SKIP_WEB_BUILD=1`) the server still builds: the folder is
//! left empty, and `/` then answers how to build the page.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The page's sources: a change to any of them rebuilds it.
const SOURCES: &[&str] = &[
    "src",
    "public",
    "index.html",
    "package.json",
    "package-lock.json",
    "tsconfig.json",
    "vite.config.ts",
];

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let web = manifest.join("../web-ui");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_default()).join("web-ui");
    for source in SOURCES {
        println!("cargo:rerun-if-changed={}", web.join(source).display());
    }
    println!("cargo:rerun-if-env-changed=MSMR_SKIP_WEB_BUILD");
    // The folder must exist for the embedding, built or not.
    if let Err(e) = std::fs::create_dir_all(&out) {
        println!("cargo:warning=cannot create {}: {e}", out.display());
        return;
    }
    if std::env::var_os("MSMR_SKIP_WEB_BUILD").is_some_and(|v| v != "0") {
        println!("cargo:warning=web page not built (MSMR_SKIP_WEB_BUILD)");
        return;
    }
    if let Err(why) = build(&web, &out) {
        println!("cargo:warning=web page not built: {why}; `/` will say how to build it");
        // Whatever a failed build left is not served.
        let _ = std::fs::remove_dir_all(&out);
        let _ = std::fs::create_dir_all(&out);
    }
}

fn build(web: &Path, out: &Path) -> Result<(), String> {
    let npm = if cfg!(windows) { "npm.cmd" } else { "npm" };
    let installed = web.join("node_modules/.package-lock.json");
    let lock = web.join("package-lock.json");
    let stale = match (modified(&installed), modified(&lock)) {
        (Some(installed), Some(lock)) => installed < lock,
        _ => true,
    };
    if stale {
        run(Command::new(npm)
            .args(["ci", "--no-audit", "--no-fund"])
            .current_dir(web))?;
    }
    run(Command::new(npm)
        .args(["run", "build", "--", "--outDir"])
        .arg(out)
        .arg("--emptyOutDir")
        .current_dir(web))
}

fn modified(path: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

fn run(command: &mut Command) -> Result<(), String> {
    let shown = format!("{command:?}");
    let output = command
        .output()
        .map_err(|e| format!("{shown} did not start ({e}); is Node.js installed?"))?;
    if output.status.success() {
        Ok(())
    } else {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let tail: Vec<&str> = stderr.lines().rev().take(5).collect();
        Err(format!(
            "{shown} failed ({}): {}",
            output.status,
            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
        ))
    }
}
