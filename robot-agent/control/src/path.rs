//! A bounded history of the path a leader module traced, and the point on it a follower aims at.

use nalgebra::{Isometry2, Point2};

/// Points the history holds; with the default spacing that is 0.64 m of path, more than the
/// hitch length the follower law looks back.
pub const PATH_CAPACITY: usize = 128;

/// Recorded points are at least this far apart, m.
pub const PATH_SPACING_M: f64 = 0.005;

/// The newest part of a leader's path, as a polyline in a fixed-capacity ring buffer.
#[derive(Debug, Clone)]
pub struct PathHistory {
    points: [Point2<f64>; PATH_CAPACITY],
    /// Index of the newest point.
    head: usize,
    len: usize,
}

impl Default for PathHistory {
    fn default() -> Self {
        Self {
            points: [Point2::origin(); PATH_CAPACITY],
            head: 0,
            len: 0,
        }
    }
}

impl PathHistory {
    /// Forgets the path and assumes the leader came straight along its heading (as a robot in
    /// steady straight motion did).
    pub fn seed_straight(&mut self, leader: &Isometry2<f64>) {
        self.len = 0;
        let back = -(leader.rotation * nalgebra::Vector2::x());
        for i in (0..PATH_CAPACITY).rev() {
            let p = Point2::from(leader.translation.vector + back * (i as f64 * PATH_SPACING_M));
            self.push(p);
        }
    }

    /// Number of points held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no point is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn push(&mut self, p: Point2<f64>) {
        self.head = (self.head + 1) % PATH_CAPACITY;
        self.points[self.head] = p;
        self.len = (self.len + 1).min(PATH_CAPACITY);
    }

    /// The `age`-th newest point (0 = newest).
    fn nth_newest(&self, age: usize) -> Point2<f64> {
        self.points[(self.head + PATH_CAPACITY - age) % PATH_CAPACITY]
    }

    /// Records the leader's position if it moved at least [`PATH_SPACING_M`] since the last point.
    pub fn record(&mut self, p: Point2<f64>) {
        if self.len == 0 || (p - self.nth_newest(0)).norm() >= PATH_SPACING_M {
            self.push(p);
        }
    }

    /// The point of the path, walking back from `current` (the leader's centre now), where it
    /// leaves the circle of radius `radius_m` around `hitch` for the last time before the walk
    /// passes behind the hitch: where a follower whose centre is `radius_m` behind the hitch
    /// must be to sit on the leader's path. `None` if the held path does not reach that far.
    pub fn point_behind(
        &self,
        current: Point2<f64>,
        hitch: Point2<f64>,
        radius_m: f64,
    ) -> Option<Point2<f64>> {
        // Squared distances: no square root per point on the walk.
        let r2 = radius_m * radius_m;
        let mut newer = current;
        let mut inside = (newer - hitch).norm_squared() < r2;
        for age in 0..self.len {
            let older = self.nth_newest(age);
            let outside = (older - hitch).norm_squared() >= r2;
            if inside && outside {
                return Some(circle_exit(newer, older, hitch, radius_m));
            }
            inside |= !outside;
            newer = older;
        }
        None
    }
}

/// The point on segment `a -> b` (with `a` inside the circle and `b` outside) at distance
/// `radius` from `centre`: the larger root of `|a + t (b - a) - c|^2 = r^2`.
fn circle_exit(a: Point2<f64>, b: Point2<f64>, centre: Point2<f64>, radius: f64) -> Point2<f64> {
    let d = b - a;
    let f = a - centre;
    let qa = d.norm_squared();
    if qa == 0.0 {
        return b;
    }
    let qb = 2.0 * f.dot(&d);
    let qc = f.norm_squared() - radius * radius;
    let disc = (qb * qb - 4.0 * qa * qc).max(0.0);
    let t = ((-qb + disc.sqrt()) / (2.0 * qa)).clamp(0.0, 1.0);
    a + d * t
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn straight_path_gives_the_point_straight_behind() {
        let mut h = PathHistory::default();
        let leader = Isometry2::new(Vector2::new(1.0, 0.0), 0.0);
        h.seed_straight(&leader);
        // Hitch 0.1303 m behind the leader; the follower belongs 0.1278 m behind the hitch.
        let hitch = Point2::new(1.0 - 0.1303, 0.0);
        let p = h
            .point_behind(Point2::new(1.0, 0.0), hitch, 0.1278)
            .expect("path long enough");
        assert!((p - Point2::new(1.0 - 0.2581, 0.0)).norm() < 1e-12, "{p}");
    }

    #[test]
    fn ring_buffer_keeps_only_the_newest_points() {
        let mut h = PathHistory::default();
        for i in 0..(3 * PATH_CAPACITY) {
            h.record(Point2::new(i as f64 * 0.01, 0.0));
        }
        assert_eq!(h.len(), PATH_CAPACITY);
        assert_eq!(h.nth_newest(0).x, (3 * PATH_CAPACITY - 1) as f64 * 0.01);
        // Points closer than the spacing are not recorded.
        h.record(Point2::new(
            (3 * PATH_CAPACITY - 1) as f64 * 0.01 + 0.001,
            0.0,
        ));
        assert_eq!(h.nth_newest(0).x, (3 * PATH_CAPACITY - 1) as f64 * 0.01);
    }

    #[test]
    fn too_short_a_path_gives_none() {
        let mut h = PathHistory::default();
        h.record(Point2::new(0.0, 0.0));
        assert!(
            h.point_behind(Point2::new(0.01, 0.0), Point2::new(-0.12, 0.0), 0.1278)
                .is_none()
        );
    }

    #[test]
    fn on_a_circle_the_point_is_on_the_circle() {
        // Leader on a unit circle about the origin, counter-clockwise, now at angle 1 rad.
        let mut h = PathHistory::default();
        let mut a: f64 = 0.0;
        while a < 1.0 {
            h.record(Point2::new(a.sin(), 1.0 - a.cos()));
            a += 0.001;
        }
        let now = Point2::new(1.0_f64.sin(), 1.0 - 1.0_f64.cos());
        let leader = Isometry2::new(now.coords, 1.0);
        let hitch = crate::kinematics::hitch_behind(&leader, &crate::params::Geometry::default());
        let p = h.point_behind(now, hitch, 0.1278).expect("found");
        let radius = (p - Point2::new(0.0, 1.0)).norm();
        assert!((radius - 1.0).abs() < 1e-5, "{radius}");
        assert!(((p - hitch).norm() - 0.1278).abs() < 1e-12);
    }
}
