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
    let mut best: Option<(f64, f64)> = None; // (distance, signed distance)
    for seg in path.windows(2) {
        if let Some(offset) = segment_offset(p, seg[0], seg[1])
            && best.is_none_or(|(d, _)| offset.0 < d)
        {
            best = Some(offset);
        }
    }
    best.map(|(_, s)| s)
}

/// Distance from `p` to the segment `a b` and the same signed (positive on the left), or
/// `None` for a segment of zero length.
fn segment_offset(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> Option<(f64, f64)> {
    let d = b - a;
    let len2 = d.norm_squared();
    if len2 == 0.0 {
        return None;
    }
    let t = ((p - a).dot(&d) / len2).clamp(0.0, 1.0);
    let off = p - (a + d * t);
    let dist = off.norm();
    let side = d.x * off.y - d.y * off.x;
    Some((dist, if side >= 0.0 { dist } else { -dist }))
}

/// A front path decimated to points at least `spacing` apart, with the straight line behind
/// the start (the robot arrived in steady straight motion along +x from the origin) in front of
/// it, and the cumulative arc length of every point.
#[derive(Debug, Clone, Default)]
pub struct TracedPath {
    points: Vec<Point2<f64>>,
    arc_m: Vec<f64>,
    /// The segment nearest the last point asked about (where the next search starts).
    nearest: std::cell::Cell<usize>,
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
        let (points, arc) = (&self.points[first..], &self.arc_m[first..]);
        // Exactly [`signed_distance_to_path`], without visiting every segment: a path point
        // `s` metres of arc past `a` is at least `|p - a| - s` from `p`, so once a distance
        // `bound` is known, the segments ending within `|p - a| - bound` of arc after `a`
        // cannot be nearer and are jumped over. The bound starts at the segment nearest last
        // time (the rear moves little between ticks), so most of the window is jumped.
        let hint = self
            .nearest
            .get()
            .saturating_sub(first)
            .min(points.len().saturating_sub(2));
        let mut bound = points
            .get(hint + 1)
            .and_then(|&b| segment_offset(p, points[hint], b))
            .map_or(f64::INFINITY, |(d, _)| d);
        let mut best: Option<(usize, f64, f64)> = None; // (segment, distance, signed)
        let mut i = 0;
        while i + 1 < points.len() {
            let a = points[i];
            if let Some((d, signed)) = segment_offset(p, a, points[i + 1])
                && best.is_none_or(|(_, b, _)| d < b)
            {
                best = Some((i, d, signed));
                bound = bound.min(d);
            }
            let reach = arc[i] + ((p - a).norm() - bound);
            i = if reach > arc[i + 1] {
                arc.partition_point(|&s| s < reach)
                    .saturating_sub(1)
                    .max(i + 1)
            } else {
                i + 1
            };
        }
        let (segment, _, signed) = best?;
        self.nearest.set(first + segment);
        Some(signed)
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
    fn cross_track_equals_the_distance_to_every_segment() {
        // A wavy path of varying curvature, and points all around it, near and far.
        let mut t = TracedPath::behind_start(Point2::origin());
        for i in 0..=2000 {
            let x = i as f64 * 0.0015;
            let p = Point2::new(x, 0.3 * (7.0 * x).sin() * (1.0 + x));
            t.record(p);
        }
        let end = *t.arc_m.last().expect("arc");
        let first = t
            .arc_m
            .partition_point(|&s| s < end - XTRACK_WINDOW_M)
            .saturating_sub(1);
        for k in 0..400 {
            let angle = k as f64 * 0.37;
            let radius = 0.002 * k as f64;
            let last = t.points[t.points.len() - 1];
            let p = Point2::new(
                last.x - 0.4 + radius * angle.cos(),
                last.y + radius * angle.sin(),
            );
            let fast = t.cross_track_m(p).expect("path");
            let every = signed_distance_to_path(p, &t.points[first..]).expect("path");
            assert_eq!(fast, every, "at {p}");
        }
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
}
