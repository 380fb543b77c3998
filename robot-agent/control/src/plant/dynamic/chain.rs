//! Chain mechanics in minimal coordinates: centres, Jacobian rows, mass matrix, velocity bias.
//!
//! Coordinates `q = (x_0, y_0, theta_0, ..., theta_{N-1})`, module 0 at the front. The centres
//! follow from the corrected Eq. 2 (`docs/paper.md`), applied joint by joint:
//! `p_{k+1} = p_k - d1 e_k - d2 e_{k+1}`, i.e. `p_k = p_0 - sum_j c_kj e_j` with lever
//! coefficients `c_kj = d1 [j < k] + d2 [1 <= j <= k]`. Since `de_j/dtheta_j = n_j`, the
//! centre velocity is `p_k' = J_k q' = p_0' - sum_j c_kj theta_j' n_j` (corrected Eq. 3) and,
//! since `dn_j/dtheta_j = -e_j`, its acceleration is `J_k q'' + a_k` with the velocity-product
//! term `a_k = sum_j c_kj theta_j'^2 e_j` (corrected Eq. 4).
//!
//! The equations of motion come from virtual work (Kane's method):
//! `sum_k J_k^T (m p_k'') + I_k theta_k'' = Q`, so
//! `M(q) = sum_k (m J_k^T J_k + I_k e_theta_k e_theta_k^T)` and `bias = sum_k m J_k^T a_k`.
//! With `S_j = m sum_k c_kj` and `C_ij = m sum_k c_ki c_kj` (constants), the entries are
//! `M_xy,xy = N m I`, `M_xy,theta_j = -S_j n_j`, `M_theta_i,theta_j = C_ij cos(theta_i - theta_j)
//! + I_i delta_ij`, and `bias_xy = sum_j S_j theta_j'^2 e_j`,
//! `bias_theta_i = -sum_j C_ij theta_j'^2 sin(theta_j - theta_i)`.
//! A force `F` at a point `r` from module `k`'s centre enters as `Q = J_k^T F + e_theta_k (r x F)`.

use crate::params::Params;
use nalgebra::{DMatrix, DVector, Vector2};

/// Index of module `k`'s heading in `q`.
pub const fn heading_index(k: usize) -> usize {
    2 + k
}

/// The constant part of the chain's mechanics, and the functions of `(q, q')` built on it.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    modules: usize,
    d1_m: f64,
    d2_m: f64,
    mass_kg: f64,
    /// Yaw inertia of each module about its centre, kg m^2.
    inertia_kg_m2: Vec<f64>,
    /// `c_kj` at `k * modules + j`, m.
    lever_m: Vec<f64>,
    /// `S_j = m sum_k c_kj`, kg m.
    translation_coupling_kg_m: Vec<f64>,
    /// `C_ij = m sum_k c_ki c_kj` at `i * modules + j`, kg m^2.
    rotation_coupling_kg_m2: Vec<f64>,
}

/// Sines and cosines of the module headings, computed once per step.
#[derive(Debug, Clone, PartialEq)]
pub struct Headings {
    /// `cos(theta_k)`.
    pub cos: Vec<f64>,
    /// `sin(theta_k)`.
    pub sin: Vec<f64>,
}

impl Headings {
    /// Storage for `modules` headings, all zero.
    pub fn new(modules: usize) -> Self {
        Self {
            cos: vec![1.0; modules],
            sin: vec![0.0; modules],
        }
    }

    /// Fills from the coordinates `q`.
    pub fn update(&mut self, q: &DVector<f64>) {
        for (k, (c, s)) in self.cos.iter_mut().zip(self.sin.iter_mut()).enumerate() {
            (*s, *c) = q[heading_index(k)].sin_cos();
        }
    }

    /// Forward unit vector `e_k`.
    pub fn forward(&self, k: usize) -> Vector2<f64> {
        Vector2::new(self.cos[k], self.sin[k])
    }

    /// Left unit vector `n_k`.
    pub fn left(&self, k: usize) -> Vector2<f64> {
        Vector2::new(-self.sin[k], self.cos[k])
    }

    /// `cos(theta_i - theta_j) = e_i . e_j = n_i . n_j`.
    fn cos_diff(&self, i: usize, j: usize) -> f64 {
        self.cos[i] * self.cos[j] + self.sin[i] * self.sin[j]
    }

    /// `sin(theta_i - theta_j) = e_i . n_j`.
    fn sin_diff(&self, i: usize, j: usize) -> f64 {
        self.sin[i] * self.cos[j] - self.cos[i] * self.sin[j]
    }
}

impl Chain {
    /// The chain of `params.modules` modules.
    pub fn new(params: &Params) -> Self {
        let modules = params.modules.max(1);
        let g = &params.geometry;
        let m = params.body.mass_kg;
        let lever = |k: usize, j: usize| {
            let behind = if j < k { g.d1_m } else { 0.0 };
            let ahead = if (1..=k).contains(&j) { g.d2_m } else { 0.0 };
            behind + ahead
        };
        let lever_m: Vec<f64> = (0..modules * modules)
            .map(|kj| lever(kj / modules, kj % modules))
            .collect();
        let translation_coupling_kg_m = (0..modules)
            .map(|j| m * (0..modules).map(|k| lever(k, j)).sum::<f64>())
            .collect();
        let rotation_coupling_kg_m2 = (0..modules * modules)
            .map(|ij| {
                let (i, j) = (ij / modules, ij % modules);
                m * (0..modules).map(|k| lever(k, i) * lever(k, j)).sum::<f64>()
            })
            .collect();
        let inertia_kg_m2 = (0..modules)
            .map(|k| {
                if k == 0 {
                    params.body.front_inertia_kg_m2
                } else {
                    params.body.rear_inertia_kg_m2
                }
            })
            .collect();
        Self {
            modules,
            d1_m: g.d1_m,
            d2_m: g.d2_m,
            mass_kg: m,
            inertia_kg_m2,
            lever_m,
            translation_coupling_kg_m,
            rotation_coupling_kg_m2,
        }
    }

    /// Number of modules `N`.
    pub fn modules(&self) -> usize {
        self.modules
    }

    /// Number of coordinates, `N + 2`.
    pub fn dofs(&self) -> usize {
        self.modules + 2
    }

    /// `c_kj`, m.
    fn lever(&self, k: usize, j: usize) -> f64 {
        self.lever_m[k * self.modules + j]
    }

    /// Centre of every module (corrected Eq. 2), written to `out` (length `N`).
    pub fn centres(&self, q: &DVector<f64>, h: &Headings, out: &mut [Vector2<f64>]) {
        let mut p = Vector2::new(q[0], q[1]);
        for (k, slot) in out.iter_mut().enumerate().take(self.modules) {
            if k > 0 {
                p -= self.d1_m * h.forward(k - 1) + self.d2_m * h.forward(k);
            }
            *slot = p;
        }
    }

    /// Centre velocity of every module (corrected Eq. 3), written to `out` (length `N`).
    pub fn centre_velocities(&self, u: &DVector<f64>, h: &Headings, out: &mut [Vector2<f64>]) {
        let mut v = Vector2::new(u[0], u[1]);
        for (k, slot) in out.iter_mut().enumerate().take(self.modules) {
            if k > 0 {
                v -= self.d1_m * u[heading_index(k - 1)] * h.left(k - 1)
                    + self.d2_m * u[heading_index(k)] * h.left(k);
            }
            *slot = v;
        }
    }

    /// Kinetic energy of the bodies, J: `sum_k (m |p_k'|^2 + I_k theta_k'^2) / 2`, computed from
    /// the module velocities directly (a check on the mass matrix, not through it).
    pub fn kinetic_energy_j(&self, u: &DVector<f64>, h: &Headings) -> f64 {
        let mut v = Vector2::new(u[0], u[1]);
        let mut energy = 0.0;
        for k in 0..self.modules {
            if k > 0 {
                v -= self.d1_m * u[heading_index(k - 1)] * h.left(k - 1)
                    + self.d2_m * u[heading_index(k)] * h.left(k);
            }
            let w = u[heading_index(k)];
            energy += 0.5 * (self.mass_kg * v.norm_squared() + self.inertia_kg_m2[k] * w * w);
        }
        energy
    }

    /// Row `a^T J_k` for a unit vector `a = e_k` (`along_heading`) or `n_k`, written to `out`
    /// (length `N + 2`): the component of module `k`'s centre velocity along `a` is `out . q'`.
    pub fn centre_row(&self, k: usize, along_heading: bool, h: &Headings, out: &mut [f64]) {
        let a = if along_heading {
            h.forward(k)
        } else {
            h.left(k)
        };
        out[0] = a.x;
        out[1] = a.y;
        for j in 0..self.modules {
            // a . n_j: for a = e_k it is sin(theta_k - theta_j), for a = n_k cos(theta_k - theta_j).
            let a_dot_n_j = if along_heading {
                h.sin_diff(k, j)
            } else {
                h.cos_diff(k, j)
            };
            out[heading_index(j)] = -self.lever(k, j) * a_dot_n_j;
        }
    }

    /// Mass matrix `M(q)`, written in full (both triangles) to `out` (`N + 2` square).
    pub fn mass_matrix(&self, h: &Headings, out: &mut DMatrix<f64>) {
        let n = self.modules;
        let total_kg = n as f64 * self.mass_kg;
        out[(0, 0)] = total_kg;
        out[(1, 1)] = total_kg;
        out[(0, 1)] = 0.0;
        out[(1, 0)] = 0.0;
        for j in 0..n {
            let coupling = -self.translation_coupling_kg_m[j] * h.left(j);
            let c = heading_index(j);
            out[(0, c)] = coupling.x;
            out[(c, 0)] = coupling.x;
            out[(1, c)] = coupling.y;
            out[(c, 1)] = coupling.y;
            for i in 0..n {
                let mut entry = self.rotation_coupling_kg_m2[i * n + j] * h.cos_diff(i, j);
                if i == j {
                    entry += self.inertia_kg_m2[i];
                }
                out[(heading_index(i), c)] = entry;
            }
        }
    }

    /// Velocity-product (centripetal) generalised force `bias(q, q') = sum_k m J_k^T a_k`,
    /// written to `out`; the equations of motion are `M q'' + bias = Q`.
    pub fn bias(&self, h: &Headings, u: &DVector<f64>, out: &mut DVector<f64>) {
        let n = self.modules;
        let mut translation = Vector2::zeros();
        for j in 0..n {
            let w = u[heading_index(j)];
            translation += self.translation_coupling_kg_m[j] * w * w * h.forward(j);
        }
        out[0] = translation.x;
        out[1] = translation.y;
        for i in 0..n {
            let mut torque = 0.0;
            for j in 0..n {
                let w = u[heading_index(j)];
                // n_i . e_j = sin(theta_j - theta_i).
                torque -= self.rotation_coupling_kg_m2[i * n + j] * w * w * h.sin_diff(j, i);
            }
            out[heading_index(i)] = torque;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::follower_pose;
    use nalgebra::Isometry2;

    fn three_module_chain() -> (Params, Chain, DVector<f64>, DVector<f64>) {
        let params = Params {
            modules: 3,
            ..Params::default()
        };
        let chain = Chain::new(&params);
        let q = DVector::from_vec(vec![0.3, -0.2, 0.4, -0.1, 0.5]);
        let u = DVector::from_vec(vec![0.07, -0.03, 0.9, -1.3, 0.6]);
        (params, chain, q, u)
    }

    fn headings(q: &DVector<f64>, modules: usize) -> Headings {
        let mut h = Headings::new(modules);
        h.update(q);
        h
    }

    fn mass(chain: &Chain, q: &DVector<f64>) -> DMatrix<f64> {
        let mut m = DMatrix::zeros(chain.dofs(), chain.dofs());
        chain.mass_matrix(&headings(q, chain.modules()), &mut m);
        m
    }

    #[test]
    fn centres_follow_the_corrected_eq_2() {
        let (params, chain, q, _) = three_module_chain();
        let mut centres = vec![Vector2::zeros(); 3];
        chain.centres(&q, &headings(&q, 3), &mut centres);
        for k in 1..3 {
            let leader = Isometry2::new(centres[k - 1], q[heading_index(k - 1)]);
            let expected = follower_pose(&leader, q[heading_index(k)], &params.geometry);
            assert!((expected.translation.vector - centres[k]).norm() < 1e-15);
        }
    }

    #[test]
    fn centre_velocities_are_the_derivative_of_the_centres() {
        let (_, chain, q, u) = three_module_chain();
        let eps = 1e-6;
        let at = |t: f64| {
            let qt = &q + &u * t;
            let mut c = vec![Vector2::zeros(); 3];
            chain.centres(&qt, &headings(&qt, 3), &mut c);
            c
        };
        let (ahead, behind) = (at(eps), at(-eps));
        let mut v = vec![Vector2::zeros(); 3];
        chain.centre_velocities(&u, &headings(&q, 3), &mut v);
        for k in 0..3 {
            assert!(((ahead[k] - behind[k]) / (2.0 * eps) - v[k]).norm() < 1e-9);
        }
    }

    #[test]
    fn rows_give_the_centre_velocity_components() {
        let (_, chain, q, u) = three_module_chain();
        let h = headings(&q, 3);
        let mut v = vec![Vector2::zeros(); 3];
        chain.centre_velocities(&u, &h, &mut v);
        let mut rows = DMatrix::zeros(6, 5);
        let mut row = [0.0; 5];
        for k in 0..3 {
            for (r, along_heading) in [(2 * k, true), (2 * k + 1, false)] {
                chain.centre_row(k, along_heading, &h, &mut row);
                rows.row_mut(r).copy_from_slice(&row);
            }
        }
        let components = &rows * &u;
        for k in 0..3 {
            assert!((components[2 * k] - v[k].dot(&h.forward(k))).abs() < 1e-15);
            assert!((components[2 * k + 1] - v[k].dot(&h.left(k))).abs() < 1e-15);
        }
    }

    #[test]
    fn mass_matrix_gives_the_kinetic_energy_and_is_positive_definite() {
        // u^T M u / 2 must equal sum (m |p_k'|^2 + I theta_k'^2) / 2 from the module velocities.
        let (_, chain, q, u) = three_module_chain();
        let m = mass(&chain, &q);
        let from_matrix = 0.5 * u.dot(&(&m * &u));
        let from_bodies = chain.kinetic_energy_j(&u, &headings(&q, 3));
        assert!((from_matrix - from_bodies).abs() < 1e-14);
        assert!((&m - m.transpose()).abs().max() == 0.0);
        assert!(m.cholesky().is_some());
    }

    #[test]
    fn bias_matches_lagrange_equations() {
        // Lagrange: M q'' + (dM/dt) q' - dT/dq = Q, so bias = M' q' - dT/dq (central differences).
        let (_, chain, q, u) = three_module_chain();
        let eps = 1e-6;
        let m_dot = (mass(&chain, &(&q + &u * eps)) - mass(&chain, &(&q - &u * eps))) / (2.0 * eps);
        let mut expected = &m_dot * &u;
        for c in 0..5 {
            let mut dq = DVector::zeros(5);
            dq[c] = eps;
            let t = |qq: &DVector<f64>| chain.kinetic_energy_j(&u, &headings(qq, 3));
            expected[c] -= (t(&(&q + &dq)) - t(&(&q - &dq))) / (2.0 * eps);
        }
        let mut bias = DVector::zeros(5);
        chain.bias(&headings(&q, 3), &u, &mut bias);
        assert!((&bias - &expected).norm() < 1e-8, "{bias} vs {expected}");
        // u . bias = u^T M' u / 2: exactly what keeps the kinetic energy of a free chain constant.
        assert!((u.dot(&bias) - 0.5 * u.dot(&(&m_dot * &u))).abs() < 1e-8);
    }
}
