//! The signals that end a process cleanly (Ctrl-C, and SIGTERM from a service manager or a
//! test harness), for the binaries of the workspace.

/// Resolves on Ctrl-C or SIGTERM. A handler that cannot be installed is reported on stderr,
/// prefixed with `program`, and the other one still works; with neither this never resolves,
/// so the process runs until it is killed rather than stopping a moving robot by surprise.
pub async fn signal(program: &str) {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::warn!("{program}: no Ctrl-C handler: {e}");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    () = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!("{program}: no SIGTERM handler ({e}); Ctrl-C only");
                ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    ctrl_c.await;
}
