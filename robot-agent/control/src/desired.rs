//! The desired yaw-joint angle for a leader turning at a given curvature: the paper's Eq. 10
//! and the exact steady-state geometry of off-axle hitching.
//!
//! Exact geometry. The leader's centre moves on a circle of radius `R` about `C`. The hitch
//! `J = p_l - d1 e_l` lies behind the centre, and since `p_l - C` is perpendicular to `e_l`,
//! `|J - C| = sqrt(R^2 + d1^2)` and the hitch lags the leader's radius line by `atan(d1 / R)`.
//! A follower rolling without slip in steady state has its velocity, hence its heading `e_f`,
//! perpendicular to `p_f - C`; with `p_f = J - d2 e_f` that gives a right triangle
//! `(C, p_f, J)` with hypotenuse `|J - C|`, so the follower runs on `R_f = sqrt(R^2 + d1^2 - d2^2)`
//! and its heading lags the hitch line by `asin(d2 / sqrt(R^2 + d1^2))`. The joint angle is the
//! sum:
//!
//! `theta_d = atan(d1 / R) + asin(d2 / sqrt(R^2 + d1^2))`
//!
//! written in the curvature `k = 1 / R` so that straight driving (`k = 0`) needs no division:
//! `theta_d = atan(d1 k) + asin(d2 k / sqrt(1 + d1^2 k^2))`. Eq. 10, `(d1 + d2) k`, is its
//! first-order (arc-length) approximation.

use crate::params::Geometry;

/// Which formula gives the desired joint angle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DesiredModel {
    /// The paper's Eq. 10, `(d1 + d2) / r_IC`.
    #[default]
    Paper,
    /// The exact steady-state geometry of off-axle hitching.
    Exact,
}

impl std::str::FromStr for DesiredModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        crate::parse_name(s, "desired-angle model", "paper or exact")
    }
}

/// Eq. 10 (corrected): `theta_d = (d1 + d2) k`, rad, for leader curvature `k` (1/m).
pub fn paper_rad(curvature_per_m: f64, g: &Geometry) -> f64 {
    (g.d1_m + g.d2_m) * curvature_per_m
}

/// Exact steady-state joint angle, rad, for leader curvature `k` (1/m); odd in `k`.
pub fn exact_rad(curvature_per_m: f64, g: &Geometry) -> f64 {
    let k = curvature_per_m;
    let lag_of_hitch = (g.d1_m * k).atan();
    // asin's argument stays within [-1, 1]: it only reaches 1 when the circle is so tight that
    // no rolling follower fits (R^2 + d1^2 <= d2^2); the turn limit keeps commands far from it.
    let lag_of_follower = (g.d2_m * k / (1.0 + g.d1_m * g.d1_m * k * k).sqrt())
        .clamp(-1.0, 1.0)
        .asin();
    lag_of_hitch + lag_of_follower
}

/// Desired joint angle for the chosen model, rad.
pub fn desired_rad(model: DesiredModel, curvature_per_m: f64, g: &Geometry) -> f64 {
    match model {
        DesiredModel::Paper => paper_rad(curvature_per_m, g),
        DesiredModel::Exact => exact_rad(curvature_per_m, g),
    }
}

/// Steady-state curvature of the follower when its leader runs at curvature `k`:
/// `1 / sqrt(R^2 + d1^2 - d2^2)`, i.e. `k / sqrt(1 + (d1^2 - d2^2) k^2)`, 1/m.
pub fn follower_curvature_per_m(curvature_per_m: f64, g: &Geometry) -> f64 {
    let k = curvature_per_m;
    let s = 1.0 + (g.d1_m * g.d1_m - g.d2_m * g.d2_m) * k * k;
    k / s.max(f64::MIN_POSITIVE).sqrt()
}

/// Largest steady-state joint angle of an `modules`-long chain whose front runs at curvature
/// `k`: each joint's angle is [`exact_rad`] of its leader's curvature, and each follower's
/// curvature follows from [`follower_curvature_per_m`].
pub fn chain_joint_max_rad(curvature_per_m: f64, modules: usize, g: &Geometry) -> f64 {
    let mut k = curvature_per_m.abs();
    let mut largest: f64 = 0.0;
    for _ in 1..modules {
        largest = largest.max(exact_rad(k, g));
        k = follower_curvature_per_m(k, g);
    }
    largest
}

/// The turn limit of Eq. 16 for two modules, in curvature: `|omega| / |v| < theta_max / (d1 + d2)`.
/// In wheel speeds it reads `|w_r - w_l| < theta_max w |w_r + w_l| / (2 (d1 + d2))`.
pub fn eq16_curvature_max_per_m(joint_max_rad: f64, g: &Geometry) -> f64 {
    joint_max_rad / (g.d1_m + g.d2_m)
}

/// The general turn limit for an `modules`-long chain: the largest front curvature (1/m) at
/// which no joint's exact steady-state angle exceeds `joint_max_rad`.
///
/// Derivation: in steady state every module runs on a circle about the same centre, with radii
/// `R_{i+1}^2 = R_i^2 + d1^2 - d2^2`. With `d1 > d2` (Table 1) the radii grow down the chain
/// and the first joint binds, so the limit equals the two-module one; with `d2 > d1` they shrink
/// and the last joint binds, so longer chains turn less tightly. The angle is monotonic in the
/// curvature, so bisection finds the limit.
pub fn chain_curvature_max_per_m(joint_max_rad: f64, modules: usize, g: &Geometry) -> f64 {
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    while chain_joint_max_rad(hi, modules, g) < joint_max_rad && hi < 1e6 {
        hi *= 2.0;
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if chain_joint_max_rad(mid, modules, g) < joint_max_rad {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{follower_pose, left};
    use nalgebra::{Isometry2, Vector2};
    use std::f64::consts::FRAC_PI_4;

    const G: Geometry = Geometry::TABLE_1;

    /// Independent check of the exact angle: put the leader on a circle, then search numerically
    /// for the follower heading whose centre velocity under rigid rotation about the circle's
    /// centre is along its own heading (no lateral slip).
    fn exact_by_search(radius_m: f64) -> f64 {
        let centre = Vector2::new(0.0, radius_m);
        let leader = Isometry2::new(Vector2::zeros(), 0.0);
        // Lateral velocity of the follower centre when the whole chain rotates about `centre`.
        let lateral = |phi: f64| {
            let f = follower_pose(&leader, -phi, &G);
            let r = f.translation.vector - centre;
            let vel = Vector2::new(-r.y, r.x); // omega = 1 about the centre
            vel.dot(&left(-phi))
        };
        let (mut lo, mut hi) = (0.0, 1.5);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if lateral(lo).signum() == lateral(mid).signum() {
                lo = mid
            } else {
                hi = mid
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn exact_matches_an_independent_search_at_several_radii() {
        for radius in [0.4, 0.5, 1.0, 2.0, 5.0, 20.0] {
            let formula = exact_rad(1.0 / radius, &G);
            let searched = exact_by_search(radius);
            assert!(
                (formula - searched).abs() < 1e-9,
                "R={radius}: {formula} vs {searched}"
            );
        }
    }

    #[test]
    fn paper_and_exact_agree_to_first_order() {
        // At R = 1 m Eq. 10 gives (0.1303 + 0.1278) = 0.2581 rad; the exact angle is
        // atan(0.1303) + asin(0.1278 / sqrt(1 + 0.1303^2)) = 0.12957 + 0.12710 = 0.25667 rad.
        assert!((paper_rad(1.0, &G) - 0.2581).abs() < 1e-12);
        assert!((exact_rad(1.0, &G) - 0.25667).abs() < 1e-4);
        // At R = 20 m they agree to 1e-5 rad; at R = 0.5 m the approximation is 2% high.
        assert!((paper_rad(0.05, &G) - exact_rad(0.05, &G)).abs() < 1e-5);
        let (p, e) = (paper_rad(2.0, &G), exact_rad(2.0, &G));
        assert!(p > e && (p - e) / e < 0.03, "{p} {e}");
    }

    #[test]
    fn straight_driving_wants_a_straight_joint() {
        assert_eq!(exact_rad(0.0, &G), 0.0);
        assert_eq!(paper_rad(0.0, &G), 0.0);
        assert_eq!(follower_curvature_per_m(0.0, &G), 0.0);
        assert!((exact_rad(-1.0, &G) + exact_rad(1.0, &G)).abs() < 1e-15);
    }

    #[test]
    fn eq16_for_table_1() {
        // pi/4 / 0.2581 = 3.0430 1/m: the tightest front radius is 0.3286 m.
        let k = eq16_curvature_max_per_m(FRAC_PI_4, &G);
        assert!((k - 3.0430).abs() < 1e-4, "{k}");
        // In wheel speeds at 8 cm/s (w_r + w_l = 2 * 1.5748 rad/s), Eq. 16 allows
        // |w_r - w_l| < pi/4 * 0.2692 * 3.1496 / 0.5162 = 1.2900 rad/s, which is the same limit
        // as omega < k v = 0.24344 rad/s converted by Eq. 7 (times w / r_w).
        let sum = 2.0 * 0.08 / G.wheel_radius_m;
        let diff_max = FRAC_PI_4 * G.width_m * sum / (2.0 * (G.d1_m + G.d2_m));
        assert!((diff_max - 1.2900).abs() < 1e-3, "{diff_max}");
        assert!((diff_max - k * 0.08 * G.width_m / G.wheel_radius_m).abs() < 1e-12);
    }

    #[test]
    fn chain_limit_keeps_every_joint_inside_its_range() {
        for modules in 2..=6 {
            let k = chain_curvature_max_per_m(FRAC_PI_4, modules, &G);
            assert!((chain_joint_max_rad(k, modules, &G) - FRAC_PI_4).abs() < 1e-9);
            // d1 > d2: the first joint binds, so the limit does not depend on the length.
            assert!((k - chain_curvature_max_per_m(FRAC_PI_4, 2, &G)).abs() < 1e-9);
        }
        // With d2 > d1 the radii shrink down the chain and longer chains must turn less.
        let swapped = Geometry {
            d1_m: G.d2_m,
            d2_m: G.d1_m + 0.05,
            ..G
        };
        let k2 = chain_curvature_max_per_m(FRAC_PI_4, 2, &swapped);
        let k5 = chain_curvature_max_per_m(FRAC_PI_4, 5, &swapped);
        assert!(k5 < k2, "{k5} {k2}");
    }
}
