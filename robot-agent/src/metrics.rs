//! Path metrics of a simulated run: circle fits, the rear's cross-track error from the front's
//! path, settling time, joint angles (the contract's `metrics.json`).

use nalgebra::{Matrix3, Point2, Vector3};

/// A least-squares circle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre, m.
    pub centre: Point2<f64>,
    /// Radius, m.
    pub radius_m: f64,
}

/// Fits a circle to points by linear least squares (the Kasa fit: `x^2 + y^2 + a x + b y + c = 0`
/// solved for `a, b, c` through the normal equations). `None` for fewer than three points or
/// collinear ones.
pub fn fit_circle(points: &[Point2<f64>]) -> Option<Circle> {
    if points.len() < 3 {
        return None;
    }
    // Centre the data first: the normal equations are badly conditioned far from the origin.
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(nalgebra::Vector2::zeros(), |acc, p| acc + p.coords)
        / n;
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in points {
        let (x, y) = (p.x - mean.x, p.y - mean.y);
        let row = Vector3::new(x, y, 1.0);
        ata += row * row.transpose();
        atb += row * -(x * x + y * y);
    }
    let sol = ata.lu().solve(&atb)?;
    let (a, b, c) = (sol[0], sol[1], sol[2]);
    let r2 = (a * a + b * b) / 4.0 - c;
    (r2 > 0.0 && r2.is_finite()).then(|| Circle {
        centre: Point2::new(-a / 2.0 + mean.x, -b / 2.0 + mean.y),
        radius_m: r2.sqrt(),
    })
}

/// Signed distance from `p` to the polyline `path` (positive: `p` is left of the path's
/// direction of travel), or `None` for a path of fewer than two points.
pub fn signed_distance_to_path(p: Point2<f64>, path: &[Point2<f64>]) -> Option<f64> {
    let mut best: Option<(f64, f64)> = None; // (distance^2, signed distance)
    for seg in path.windows(2) {
        let (a, b) = (seg[0], seg[1]);
        let d = b - a;
        let len2 = d.norm_squared();
        if len2 == 0.0 {
            continue;
        }
        let t = ((p - a).dot(&d) / len2).clamp(0.0, 1.0);
        let q = a + d * t;
        let off = p - q;
        let dist2 = off.norm_squared();
        if best.is_none_or(|(b2, _)| dist2 < b2) {
            let side = d.x * off.y - d.y * off.x;
            let dist = dist2.sqrt();
            best = Some((dist2, if side >= 0.0 { dist } else { -dist }));
        }
    }
    best.map(|(_, s)| s)
}

/// A front path decimated to points at least `spacing` apart, with the straight line behind
/// the start (the robot arrived in steady straight motion along +x from the origin) in front of
/// it, and the cumulative arc length of every point.
#[derive(Debug, Clone, Default)]
pub struct TracedPath {
    points: Vec<Point2<f64>>,
    arc_m: Vec<f64>,
}

/// Spacing of the decimated path, m.
const TRACE_SPACING_M: f64 = 0.002;
/// Length of path behind the front the cross-track error is measured against, m (contract).
pub const XTRACK_WINDOW_M: f64 = 1.0;

impl TracedPath {
    /// A path that starts with `XTRACK_WINDOW_M` of straight line behind `start` along +x.
    pub fn behind_start(start: Point2<f64>) -> Self {
        let mut t = Self::default();
        let steps = (XTRACK_WINDOW_M / TRACE_SPACING_M).round() as usize;
        for i in (1..=steps).rev() {
            t.push(Point2::new(start.x - i as f64 * TRACE_SPACING_M, start.y));
        }
        t.push(start);
        t
    }

    fn push(&mut self, p: Point2<f64>) {
        let arc = match (self.points.last(), self.arc_m.last()) {
            (Some(last), Some(s)) => s + (p - last).norm(),
            _ => 0.0,
        };
        self.points.push(p);
        self.arc_m.push(arc);
    }

    /// Adds the front's position if it moved far enough since the last point.
    pub fn record(&mut self, p: Point2<f64>) {
        match self.points.last() {
            Some(last) if (p - last).norm() < TRACE_SPACING_M => {}
            _ => self.push(p),
        }
    }

    /// Signed cross-track error of `p` from the last [`XTRACK_WINDOW_M`] of the path.
    pub fn cross_track_m(&self, p: Point2<f64>) -> Option<f64> {
        let end = *self.arc_m.last()?;
        let first = self
            .arc_m
            .partition_point(|&s| s < end - XTRACK_WINDOW_M)
            .saturating_sub(1);
        signed_distance_to_path(p, &self.points[first..])
    }
}

/// Seconds after `entry_s` from which `|error|` stays below `threshold`: 0 if it never exceeded
/// it, `None` if it still exceeds it at the end. `series` is `(time, error)` after the entry.
pub fn settle_time_s(series: &[(f64, f64)], entry_s: f64, threshold: f64) -> Option<f64> {
    match series.iter().rposition(|&(_, e)| e.abs() >= threshold) {
        None => Some(0.0),
        Some(i) if i + 1 == series.len() => None,
        Some(i) => Some(series[i + 1].0 - entry_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_fit_recovers_a_circle() {
        let pts: Vec<_> = (0..100)
            .map(|i| {
                let a = i as f64 * 0.05;
                Point2::new(3.0 + 0.7 * a.cos(), -2.0 + 0.7 * a.sin())
            })
            .collect();
        let c = fit_circle(&pts).expect("fits");
        assert!(
            (c.radius_m - 0.7).abs() < 1e-9 && (c.centre - Point2::new(3.0, -2.0)).norm() < 1e-9
        );
        assert!(
            fit_circle(&[
                Point2::new(0.0, 0.0),
                Point2::new(1.0, 0.0),
                Point2::new(2.0, 0.0)
            ])
            .is_none()
        );
    }

    #[test]
    fn signed_distance_is_positive_on_the_left() {
        let path = [Point2::new(0.0, 0.0), Point2::new(1.0, 0.0)];
        assert!(
            (signed_distance_to_path(Point2::new(0.5, 0.2), &path).expect("path") - 0.2).abs()
                < 1e-12
        );
        assert!(
            (signed_distance_to_path(Point2::new(0.5, -0.3), &path).expect("path") + 0.3).abs()
                < 1e-12
        );
    }

    #[test]
    fn cross_track_uses_only_the_last_metre() {
        // Drive +x 2 m, then back along y = 0.5 in -x: a point at the start is 0.5 m from the
        // newest metre but on the first part of the path.
        let mut t = TracedPath::behind_start(Point2::origin());
        for i in 0..=1000 {
            t.record(Point2::new(i as f64 * 0.002, 0.0));
        }
        for i in 0..=250 {
            t.record(Point2::new(2.0, i as f64 * 0.002));
        }
        for i in 0..=1000 {
            t.record(Point2::new(2.0 - i as f64 * 0.002, 0.5));
        }
        let e = t.cross_track_m(Point2::new(0.5, 0.0)).expect("path");
        assert!((e.abs() - 0.5).abs() < 1e-9, "{e}");
    }

    #[test]
    fn settle_time_cases() {
        let s = [(1.0, 0.02), (2.0, 0.005), (3.0, 0.004)];
        assert_eq!(settle_time_s(&s, 0.5, 0.01), Some(1.5));
        assert_eq!(settle_time_s(&[(1.0, 0.001)], 0.5, 0.01), Some(0.0));
        assert_eq!(settle_time_s(&[(1.0, 0.001), (2.0, 0.02)], 0.5, 0.01), None);
    }
}
