//! Missions: named stretches of a robot's recording. Starting one closes the robot's current
//! session file and opens a new one named after the mission; ending it closes that file and
//! goes on in a plain one. The HTTP side asks through a [`Missions`] handle; the writer thread
//! does the cutting, so a mission boundary falls between two messages, never inside a file.

use proto::RobotId;
use serde::Serialize;
use tokio::sync::{mpsc, oneshot};

/// Mission requests that may wait for the recorder at once; more are refused as busy.
const REQUEST_QUEUE: usize = 16;

/// What to do with a robot's mission.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MissionChange {
    /// Start the mission `name` (ending the one running, if any).
    Start {
        /// The mission's name, trimmed and checked (`proto::MissionStart`).
        name: String,
    },
    /// End the running mission.
    End,
}

/// A request handed to the writer thread.
#[derive(Debug)]
pub(super) struct MissionRequest {
    pub(super) robot: RobotId,
    pub(super) change: MissionChange,
    /// Who asked (the token's name), for the event in the log.
    pub(super) by: String,
    pub(super) at_ns: u64,
    pub(super) reply: oneshot::Sender<Result<MissionAnswer, MissionError>>,
}

/// What the recorder did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct MissionAnswer {
    /// The robot.
    #[schema(value_type = String)]
    pub robot: RobotId,
    /// The mission started or ended.
    pub mission: String,
    /// The session file recording the robot now (`null` after ending the mission of a robot
    /// that is offline: its next file opens when it is back).
    pub session: Option<String>,
    /// The session file just finished, if one was open.
    pub closed: Option<String>,
    /// When the cut was made, ns since the Unix epoch.
    pub at_ns: u64,
}

/// Why a mission could not be started or ended.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MissionError {
    /// `DELETE` with no mission running.
    #[error("robot `{0}` has no mission running")]
    NoMission(String),
    /// The new file could not be created (full or unwritable data directory).
    #[error(
        "the recorder cannot open a new session file ({0}); the mission is kept, and its \
         recording starts when the data directory takes files again"
    )]
    Unwritable(String),
    /// Too many mission requests at once.
    #[error("the recorder is busy with other mission requests; try again")]
    Busy,
    /// The recorder is not running (it failed at start-up, or the server is stopping).
    #[error("the recorder is not running")]
    Stopped,
}

/// The HTTP side's handle on the recorder's missions; clones share one queue.
#[derive(Debug, Clone)]
pub struct Missions {
    requests: mpsc::Sender<MissionRequest>,
}

/// The recorder's end of [`Missions`].
#[derive(Debug)]
pub struct MissionInbox(pub(super) mpsc::Receiver<MissionRequest>);

impl Missions {
    /// A handle and the inbox to give [`super::run`].
    pub fn new() -> (Self, MissionInbox) {
        let (requests, inbox) = mpsc::channel(REQUEST_QUEUE);
        (Self { requests }, MissionInbox(inbox))
    }

    /// Asks the recorder to make `change` for `robot` and waits for its answer.
    pub async fn change(
        &self,
        robot: RobotId,
        change: MissionChange,
        by: &str,
        at_ns: u64,
    ) -> Result<MissionAnswer, MissionError> {
        let (reply, answer) = oneshot::channel();
        let request = MissionRequest {
            robot,
            change,
            by: by.to_owned(),
            at_ns,
            reply,
        };
        self.requests.try_send(request).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => MissionError::Busy,
            mpsc::error::TrySendError::Closed(_) => MissionError::Stopped,
        })?;
        answer.await.map_err(|_dropped| MissionError::Stopped)?
    }
}

/// The part of a session id a mission's name gives: ASCII letters and digits lowercased, every
/// other run of characters one `-`, at most `max_len` long (empty if nothing is left).
pub fn slug(name: &str, max_len: usize) -> String {
    let mut out = String::with_capacity(max_len);
    for c in name.chars() {
        if out.len() >= max_len {
            break;
        }
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.is_empty() && !out.ends_with('-') {
            out.push('-');
        }
    }
    while out.ends_with('-') {
        out.pop();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_are_safe_in_an_id_and_bounded() {
        assert_eq!(
            slug("Hull port side, frame 40", 32),
            "hull-port-side-frame-40"
        );
        assert_eq!(slug("Tank #3 -- inspection", 8), "tank-3-i");
        assert_eq!(slug("Ballast tank", 8), "ballast");
        assert_eq!(slug("!!!", 8), "");
        assert_eq!(slug("Überprüfung", 32), "berpr-fung");
        let long = slug(&"ab ".repeat(50), 20);
        assert!(long.len() <= 20 && !long.ends_with('-'), "{long}");
    }
}
