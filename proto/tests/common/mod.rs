//! Helpers the contract's tests share: the golden examples of `docs/interface.md`.

/// The names of the contract's examples (its fenced blocks `json <name>`).
pub const EXAMPLES: [&str; 6] = [
    "drive-command",
    "robot-state",
    "estop",
    "gains",
    "event",
    "robot-info",
];

/// The public contract.
pub const INTERFACE: &str = include_str!("../../../docs/interface.md");

/// The body of the fenced block of `docs/interface.md` whose info string is `json {name}`.
/// Panics, saying which, when there is no such block, more than one, or it is not closed.
pub fn golden(name: &str) -> &'static str {
    let fence = format!("\n```json {name}\n");
    let mut found = INTERFACE.match_indices(fence.as_str());
    let (at, _) = found
        .next()
        .unwrap_or_else(|| panic!("docs/interface.md has no fenced block named `json {name}`"));
    assert!(
        found.next().is_none(),
        "docs/interface.md has more than one fenced block named `json {name}`"
    );
    let rest = &INTERFACE[at + fence.len()..];
    if rest.starts_with("```") {
        return "";
    }
    let end = rest.find("\n```").unwrap_or_else(|| {
        panic!("the fenced block `json {name}` of docs/interface.md is not closed")
    });
    &rest[..end]
}
