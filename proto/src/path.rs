//! Paths thinned for drawing: a point is kept only once it lies a given distance from the last
//! one kept, so a robot standing still or creeping adds nothing and a figure or a 3D scene of
//! an hour's drive stays small. Used by the Foxglove scene of a session, `msmr-server log
//! report`'s figure and the simulator's.

/// Appends `point` to `path` if it lies at least `step_m` from the last point (or the path is
/// empty); `at` gives a point's `(x, y)` in metres. Returns whether it was kept.
///
/// ```
/// let mut path = Vec::new();
/// let at = |p: &(f64, f64)| *p;
/// assert!(proto::path::push_if_moved(&mut path, (0.0, 0.0), at, 0.01));
/// assert!(!proto::path::push_if_moved(&mut path, (0.005, 0.0), at, 0.01));
/// assert!(proto::path::push_if_moved(&mut path, (0.0, 0.01), at, 0.01));
/// assert_eq!(path, [(0.0, 0.0), (0.0, 0.01)]);
/// ```
pub fn push_if_moved<T>(
    path: &mut Vec<T>,
    point: T,
    at: impl Fn(&T) -> (f64, f64),
    step_m: f64,
) -> bool {
    let (x, y) = at(&point);
    let moved = path.last().is_none_or(|last| {
        let (lx, ly) = at(last);
        (x - lx).hypot(y - ly) >= step_m
    });
    if moved {
        path.push(point);
    }
    moved
}
