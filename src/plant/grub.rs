//! The Grub: a single-link pneumatic continuum joint, modelled as a constant-curvature arc of thin disks bent by four
//! pressure chambers. The derivation of every formula here is in docs/grub.md.

use crate::plant::dynamics::{Bounds, Instances, Ode, Plant, Signal};
use crate::plant::rk4::OdeInstances;
use std::f64::consts::{FRAC_PI_2, TAU};

static STATES: [Signal; 8] = [
    Signal { name: "p0", unit: "kPa" },
    Signal { name: "p1", unit: "kPa" },
    Signal { name: "p2", unit: "kPa" },
    Signal { name: "p3", unit: "kPa" },
    Signal { name: "u_dot", unit: "rad/s" },
    Signal { name: "v_dot", unit: "rad/s" },
    Signal { name: "u", unit: "rad" },
    Signal { name: "v", unit: "rad" },
];
static INPUTS: [Signal; 4] = [
    Signal { name: "p0_cmd", unit: "kPa" },
    Signal { name: "p1_cmd", unit: "kPa" },
    Signal { name: "p2_cmd", unit: "kPa" },
    Signal { name: "p3_cmd", unit: "kPa" },
];

/// Largest chamber pressure, kPa.
const P_MAX: f64 = 275.0;

/// Physical constants of the Grub. `Default` is the identified set.
#[derive(Clone, Debug, PartialEq)]
pub struct GrubParams {
    /// Total mass of the bending segment, kg.
    pub mass: f64,
    /// Arc length of the segment, m.
    pub height: f64,
    /// Radius of the disks the segment is made of, m.
    pub radius: f64,
    /// Joint stiffness K (the same on u and v), N·m/rad.
    pub stiffness: f64,
    /// Joint damping D (the same on u and v), N·m·s/rad.
    pub damping: f64,
    /// Rate of the first-order pressure response ṗ = α (p_cmd − p), 1/s.
    pub alpha: f64,
    /// Torque per kPa of pressure difference between opposing chambers, N·m/kPa.
    pub torque_per_kpa: f64,
    /// m/s²
    pub gravity: f64,
}

impl Default for GrubParams {
    fn default() -> Self {
        Self {
            mass: 5.0,
            height: 0.23,
            radius: 0.095,
            stiffness: 14.07,
            damping: 2.73,
            alpha: 2.856,
            torque_per_kpa: 0.15,
            gravity: 9.81,
        }
    }
}

/// Power-series terms kept; at the switch point the first omitted one is below 1e-18 of the sum.
const TERMS: usize = 14;

/// Below this ρ = φ² the inertia and gravity functions come from their power series in ρ, above it from their
/// closed forms. The closed forms lose digits to cancellation as φ shrinks (c′ is the worst: ~1e-11 relative at
/// φ = 1, ~1e-13 at 1.5), the series converge like (2φ)^{2n}/(2n+1)!; φ = 1.5 keeps both near machine precision.
const RHO_SWITCH: f64 = 2.25;

/// The scalar functions of ρ = u² + v² that the dynamics need: M(q) = b I + c q qᵀ, V = V(ρ), and ρ-derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Terms {
    b: f64,
    c: f64,
    b_rho: f64,
    c_rho: f64,
    v_rho: f64,
}

/// A single-link pneumatic continuum joint; state [p0..p3, u̇, v̇, u, v], input four pressure commands.
#[derive(Clone, Debug)]
pub struct Grub {
    params: GrubParams,
    bounds: Bounds,
    /// Series coefficients in ρ of b, c and V.
    b_series: [f64; TERMS],
    c_series: [f64; TERMS],
    v_series: [f64; TERMS],
}

/// 1 / n!
fn inv_factorial(n: u32) -> f64 {
    (1..=n).fold(1.0, |acc, k| acc / k as f64)
}

/// Value and derivative of Σ c_k x^k by Horner's rule.
fn horner(c: &[f64; TERMS], x: f64) -> (f64, f64) {
    let mut p = c[TERMS - 1];
    let mut dp = 0.0;
    for &ck in c[..TERMS - 1].iter().rev() {
        dp = dp * x + p;
        p = p * x + ck;
    }
    (p, dp)
}

impl Grub {
    pub fn new(params: GrubParams) -> Self {
        let bounds = Bounds {
            x_min: vec![0.0, 0.0, 0.0, 0.0, -TAU, -TAU, -FRAC_PI_2, -FRAC_PI_2],
            x_max: vec![P_MAX, P_MAX, P_MAX, P_MAX, TAU, TAU, FRAC_PI_2, FRAC_PI_2],
            u_min: vec![0.0; 4],
            u_max: vec![P_MAX; 4],
        };
        let (m, h2, r2) = (params.mass, params.height * params.height, params.radius * params.radius);
        // Coefficients of ρ^k in the s-integrals (docs/grub.md, "Series"); one more of a and b than kept, because
        // c = (a − b)/ρ drops the constant term.
        let mut a = [0.0; TERMS + 1];
        let mut b = [0.0; TERMS + 1];
        for k in 0..=TERMS {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let kf = k as f64;
            let a1 = sign * (4.0 * kf + 6.0) * inv_factorial(2 * k as u32 + 5);
            let g4 = sign * (0.5 * 4f64.powi(k as i32 + 2) - 2.0) * inv_factorial(2 * k as u32 + 5);
            let g2 = -sign * (0.5 * 4f64.powi(k as i32 + 1) - 2.0) * inv_factorial(2 * k as u32 + 3);
            let f2 = sign * 2.0 * 4f64.powi(k as i32) * inv_factorial(2 * k as u32 + 3);
            a[k] = m * h2 * a1 + if k == 0 { m * r2 / 12.0 } else { 0.0 };
            b[k] = m * (h2 * g4 + 0.25 * r2 * f2 + 0.5 * r2 * g2);
        }
        let mgh = m * params.gravity * params.height;
        let mut b_series = [0.0; TERMS];
        let mut c_series = [0.0; TERMS];
        let mut v_series = [0.0; TERMS];
        for k in 0..TERMS {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            b_series[k] = b[k];
            c_series[k] = a[k + 1] - b[k + 1];
            v_series[k] = mgh * sign * inv_factorial(2 * k as u32 + 2);
        }
        Self { params, bounds, b_series, c_series, v_series }
    }

    pub fn params(&self) -> &GrubParams {
        &self.params
    }

    fn terms(&self, rho: f64) -> Terms {
        if rho < RHO_SWITCH {
            self.series_terms(rho)
        } else {
            self.closed_terms(rho)
        }
    }

    fn series_terms(&self, rho: f64) -> Terms {
        let (b, b_rho) = horner(&self.b_series, rho);
        let (c, c_rho) = horner(&self.c_series, rho);
        let (_, v_rho) = horner(&self.v_series, rho);
        Terms { b, c, b_rho, c_rho, v_rho }
    }

    /// The same functions from their closed forms in sin φ and cos φ; singular at φ = 0, so only for large ρ.
    fn closed_terms(&self, rho: f64) -> Terms {
        let p = &self.params;
        let (m, h2, r2) = (p.mass, p.height * p.height, p.radius * p.radius);
        let phi = rho.sqrt();
        let (s, co) = phi.sin_cos();
        let (phi3, phi4) = (rho * phi, rho * rho);
        let phi5 = phi4 * phi;
        // sin φ / φ and sin φ cos φ / φ with their φ-derivatives.
        let sinc = s / phi;
        let d_sinc = co / phi - s / rho;
        let sc = s * co / phi;
        let d_sc = (co * co - s * s) / phi - s * co / rho;
        // ∫ |∂p/∂φ|² ds / h², ∫ (1 − cos sφ)² ds, ∫ sin² sφ ds.
        let a1 = (2.0 + 2.0 * co - 4.0 * sinc + rho / 3.0) / phi4;
        let d_a1 = (-2.0 * s - 4.0 * d_sinc + 2.0 * phi / 3.0) / phi4 - 4.0 * a1 / phi;
        let ig2 = 1.5 - 2.0 * sinc + 0.5 * sc;
        let d_ig2 = -2.0 * d_sinc + 0.5 * d_sc;
        let if2 = 0.5 - 0.5 * sc;
        let d_if2 = -0.5 * d_sc;

        let a = m * (h2 * a1 + r2 / 12.0);
        let d_a = m * h2 * d_a1;
        let wg = h2 / phi4 + 0.5 * r2 / rho;
        let d_wg = -4.0 * h2 / phi5 - r2 / phi3;
        let wf = 0.25 * r2 / rho;
        let d_wf = -0.5 * r2 / phi3;
        let b = m * (wg * ig2 + wf * if2);
        let d_b = m * (d_wg * ig2 + wg * d_ig2 + d_wf * if2 + wf * d_if2);
        // d/dρ = (1 / 2φ) d/dφ.
        let a_rho = 0.5 * d_a / phi;
        let b_rho = 0.5 * d_b / phi;
        let c = (a - b) / rho;
        let c_rho = (a_rho - b_rho - c) / rho;
        let v_rho = 0.5 * m * p.gravity * p.height * (s / phi3 - 2.0 * (1.0 - co) / phi4);
        Terms { b, c, b_rho, c_rho, v_rho }
    }

    /// The Coriolis and centrifugal force C(q, q̇) q̇.
    fn coriolis_force(t: &Terms, q: [f64; 2], qd: [f64; 2]) -> [f64; 2] {
        let sigma = q[0] * qd[0] + q[1] * qd[1];
        let w2 = qd[0] * qd[0] + qd[1] * qd[1];
        let along_q = t.c_rho * sigma * sigma + (t.c - t.b_rho) * w2;
        let along_qd = 2.0 * t.b_rho * sigma;
        [along_qd * qd[0] + along_q * q[0], along_qd * qd[1] + along_q * q[1]]
    }

    fn row(&self, x: &[f64], cmd: &[f64], dx: &mut [f64]) {
        let p = &self.params;
        for i in 0..4 {
            dx[i] = p.alpha * (cmd[i] - x[i]);
        }
        let tau = [p.torque_per_kpa * (x[0] - x[1]), p.torque_per_kpa * (x[2] - x[3])];
        let qd = [x[4], x[5]];
        let q = [x[6], x[7]];
        let rho = q[0] * q[0] + q[1] * q[1];
        let t = self.terms(rho);
        let cqd = Self::coriolis_force(&t, q, qd);
        let mut f = [0.0; 2];
        for i in 0..2 {
            // g(q) = ∂V/∂q = 2 V'(ρ) q.
            f[i] = tau[i] - cqd[i] - p.damping * qd[i] - (p.stiffness + 2.0 * t.v_rho) * q[i];
        }
        // M⁻¹ = (I − c q qᵀ / a) / b with a = b + c ρ, the eigenvalue along q (Sherman–Morrison).
        let a = t.b + t.c * rho;
        let qf = (q[0] * f[0] + q[1] * f[1]) * t.c / a;
        dx[4] = (f[0] - qf * q[0]) / t.b;
        dx[5] = (f[1] - qf * q[1]) / t.b;
        dx[6] = qd[0];
        dx[7] = qd[1];
    }
}

impl Default for Grub {
    fn default() -> Self {
        Self::new(GrubParams::default())
    }
}

impl Plant for Grub {
    fn name(&self) -> &'static str {
        "grub"
    }

    fn states(&self) -> &'static [Signal] {
        &STATES
    }

    fn inputs(&self) -> &'static [Signal] {
        &INPUTS
    }

    fn bounds(&self) -> &Bounds {
        &self.bounds
    }

    /// Straight and at rest, all chambers at 200 kPa.
    fn default_state(&self) -> Vec<f64> {
        vec![200.0, 200.0, 200.0, 200.0, 0.0, 0.0, 0.0, 0.0]
    }
    fn instances(&self, x0: &[f64]) -> Box<dyn Instances> {
        OdeInstances::boxed(self.clone(), x0)
    }
}

impl Ode for Grub {
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        debug_assert_eq!(x.len() % 8, 0);
        debug_assert_eq!(u.len(), x.len() / 8 * 4);
        debug_assert_eq!(dx.len(), x.len());
        for ((x, u), dx) in x.chunks_exact(8).zip(u.chunks_exact(4)).zip(dx.chunks_exact_mut(8)) {
            self.row(x, u, dx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::rk4::Rk4;
    use crate::util::rng::Rng;

    type M2 = [[f64; 2]; 2];
    type M3 = [[f64; 3]; 3];

    impl Grub {
        fn mass_matrix(&self, q: [f64; 2]) -> M2 {
            let t = self.terms(q[0] * q[0] + q[1] * q[1]);
            let mut m = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    m[i][j] = t.c * q[i] * q[j] + if i == j { t.b } else { 0.0 };
                }
            }
            m
        }

        /// The Christoffel-symbol C(q, q̇) as a matrix (docs/grub.md).
        fn coriolis_matrix(&self, q: [f64; 2], qd: [f64; 2]) -> M2 {
            let t = self.terms(q[0] * q[0] + q[1] * q[1]);
            let sigma = q[0] * qd[0] + q[1] * qd[1];
            let mut c = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    let delta = if i == j { 1.0 } else { 0.0 };
                    let m_dot = 2.0 * t.b_rho * sigma * delta
                        + 2.0 * t.c_rho * sigma * q[i] * q[j]
                        + t.c * (qd[i] * q[j] + q[i] * qd[j]);
                    c[i][j] = 0.5 * m_dot + 0.5 * (2.0 * t.b_rho - t.c) * (qd[i] * q[j] - q[i] * qd[j]);
                }
            }
            c
        }
    }

    /// V = m g h (1 − cos φ)/φ², written through the half angle so that it is exact near φ = 0 without a series.
    fn potential(p: &GrubParams, q: [f64; 2]) -> f64 {
        let half = 0.5 * (q[0] * q[0] + q[1] * q[1]).sqrt();
        let sinc = if half == 0.0 { 1.0 } else { half.sin() / half };
        0.5 * p.mass * p.gravity * p.height * sinc * sinc
    }

    fn gravity_by_differences(p: &GrubParams, q: [f64; 2]) -> [f64; 2] {
        let e = 1e-6;
        let mut g = [0.0; 2];
        for (k, gk) in g.iter_mut().enumerate() {
            let (mut hi, mut lo) = (q, q);
            hi[k] += e;
            lo[k] -= e;
            *gk = (potential(p, hi) - potential(p, lo)) / (2.0 * e);
        }
        g
    }

    fn energy(plant: &Grub, x: &[f64]) -> f64 {
        let p = plant.params();
        let (qd, q) = ([x[4], x[5]], [x[6], x[7]]);
        let m = plant.mass_matrix(q);
        let mut kinetic = 0.0;
        for i in 0..2 {
            for j in 0..2 {
                kinetic += 0.5 * qd[i] * m[i][j] * qd[j];
            }
        }
        kinetic + 0.5 * p.stiffness * (q[0] * q[0] + q[1] * q[1]) + potential(p, q)
    }

    fn random_q(rng: &mut Rng) -> [f64; 2] {
        [rng.range(-FRAC_PI_2, FRAC_PI_2), rng.range(-FRAC_PI_2, FRAC_PI_2)]
    }

    fn random_qd(rng: &mut Rng) -> [f64; 2] {
        [rng.range(-TAU, TAU), rng.range(-TAU, TAU)]
    }

    /// Configurations in the bounds plus the ones most likely to break: near zero and on both sides of the switch.
    fn probe_qs(rng: &mut Rng, random: usize) -> Vec<[f64; 2]> {
        let phi_s = RHO_SWITCH.sqrt();
        let mut qs = vec![[1e-4, -2e-4], [0.3, 0.0], [0.0, -0.7], [phi_s * 0.6, phi_s * 0.8], [-phi_s, 1e-9]];
        qs.push([(phi_s + 1e-3) * 0.8, -(phi_s + 1e-3) * 0.6]);
        qs.push([FRAC_PI_2, -FRAC_PI_2]);
        qs.extend((0..random).map(|_| random_q(rng)));
        qs
    }

    fn max_abs2(m: &M2) -> f64 {
        m.iter().flatten().fold(0.0, |acc: f64, v| acc.max(v.abs()))
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite() {
        let plant = Grub::default();
        let mut rng = Rng::new(1);
        for q in probe_qs(&mut rng, 2000) {
            let m = plant.mass_matrix(q);
            assert!((m[0][1] - m[1][0]).abs() <= 1e-15 * max_abs2(&m), "{q:?}: {m:?}");
            let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
            assert!(m[0][0] > 0.0 && m[1][1] > 0.0 && det > 0.0, "{q:?}: {m:?}");
        }
    }

    #[test]
    fn mass_matrix_at_the_straight_pose_is_the_known_value() {
        for params in [GrubParams::default(), GrubParams { mass: 2.0, height: 0.5, radius: 0.3, ..Default::default() }]
        {
            let (m, h, r) = (params.mass, params.height, params.radius);
            let expect = m * h * h / 20.0 + m * r * r / 12.0;
            let mm = Grub::new(params).mass_matrix([0.0, 0.0]);
            for (i, row) in mm.iter().enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    let e = if i == j { expect } else { 0.0 };
                    assert!((v - e).abs() <= 1e-15 * expect, "M(0)[{i}][{j}] = {v}, expected {e}");
                }
            }
        }
    }

    /// Nodes and weights of n-point Gauss–Legendre quadrature on [0, 1], by Newton's method on P_n.
    fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
        (0..n)
            .map(|i| {
                let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
                let mut dp = 0.0;
                for _ in 0..100 {
                    let (mut p0, mut p1) = (1.0, x);
                    for k in 2..=n {
                        let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                        p0 = p1;
                        p1 = p2;
                    }
                    dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                    let step = p1 / dp;
                    x -= step;
                    if step.abs() < 1e-16 {
                        break;
                    }
                }
                (0.5 * (1.0 - x), 1.0 / ((1.0 - x * x) * dp * dp))
            })
            .collect()
    }

    /// The slice at arc fraction s: h [(1 − cos sφ)/φ² (v, −u), sin(sφ)/φ], with 1 − cos = 2 sin²(·/2).
    fn slice_position(p: &GrubParams, q: [f64; 2], s: f64) -> [f64; 3] {
        let phi = (q[0] * q[0] + q[1] * q[1]).sqrt();
        let half = (0.5 * s * phi).sin();
        let lateral = 2.0 * half * half / (phi * phi);
        [p.height * lateral * q[1], -p.height * lateral * q[0], p.height * (s * phi).sin() / phi]
    }

    fn hat(w: [f64; 3]) -> M3 {
        [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]
    }

    fn mat_mul3(a: &M3, b: &M3) -> M3 {
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    }

    /// I + α [w]× + β [w]×², the shape shared by Rodrigues' formula and the SO(3) Jacobians.
    fn so3_poly(w: [f64; 3], alpha: f64, beta: f64) -> M3 {
        let k = hat(w);
        let k2 = mat_mul3(&k, &k);
        let mut out = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] = if i == j { 1.0 } else { 0.0 } + alpha * k[i][j] + beta * k2[i][j];
            }
        }
        out
    }

    fn rotation(w: [f64; 3]) -> M3 {
        let t = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        so3_poly(w, t.sin() / t, (1.0 - t.cos()) / (t * t))
    }

    /// J_r(w) = I − (1 − cos t)/t² [w]× + (t − sin t)/t³ [w]×², t = |w|.
    fn right_jacobian(w: [f64; 3]) -> M3 {
        let t = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        let (alpha, beta) = if t < 1e-3 {
            (0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0)
        } else {
            ((1.0 - t.cos()) / (t * t), (t - t.sin()) / (t * t * t))
        };
        so3_poly(w, -alpha, beta)
    }

    /// M(q) = m ∫ J_vᵀ J_v + J_ωᵀ diag(r²/4, r²/4, r²/2) J_ω ds with nothing reduced: J_v by central differences of
    /// the slice position, J_ω from the right Jacobian, the integral by 24-point Gauss–Legendre.
    fn brute_force_mass_matrix(p: &GrubParams, q: [f64; 2]) -> M2 {
        let e = 1e-6;
        let inertia = [0.25 * p.radius * p.radius, 0.25 * p.radius * p.radius, 0.5 * p.radius * p.radius];
        let mut m = [[0.0; 2]; 2];
        for (s, w) in gauss_legendre(24) {
            let mut jv = [[0.0; 2]; 3];
            for k in 0..2 {
                let (mut hi, mut lo) = (q, q);
                hi[k] += e;
                lo[k] -= e;
                let (ph, pl) = (slice_position(p, hi, s), slice_position(p, lo, s));
                for i in 0..3 {
                    jv[i][k] = (ph[i] - pl[i]) / (2.0 * e);
                }
            }
            let jr = right_jacobian([s * q[0], s * q[1], 0.0]);
            for i in 0..2 {
                for j in 0..2 {
                    let lin: f64 = (0..3).map(|k| jv[k][i] * jv[k][j]).sum();
                    let ang: f64 = (0..3).map(|k| inertia[k] * s * jr[k][i] * s * jr[k][j]).sum();
                    m[i][j] += w * p.mass * (lin + ang);
                }
            }
        }
        m
    }

    #[test]
    fn reduced_mass_matrix_matches_brute_force_quadrature() {
        let mut rng = Rng::new(2);
        let odd = GrubParams { mass: 1.3, height: 0.4, radius: 0.25, ..Default::default() };
        for params in [GrubParams::default(), odd] {
            let plant = Grub::new(params.clone());
            for q in probe_qs(&mut rng, 200) {
                let fast = plant.mass_matrix(q);
                let slow = brute_force_mass_matrix(&params, q);
                let scale = max_abs2(&slow);
                for i in 0..2 {
                    for j in 0..2 {
                        assert!((fast[i][j] - slow[i][j]).abs() < 1e-8 * scale, "{q:?}: {fast:?} vs {slow:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn right_jacobian_gives_the_body_angular_velocity_of_the_slices() {
        // ω_body = vee(Rᵀ ∂R/∂q_j) must equal s J_r(s q) e_j; this pins down the convention the mass matrix uses.
        let mut rng = Rng::new(3);
        let e = 1e-6;
        for _ in 0..50 {
            let q = random_q(&mut rng);
            let s = rng.uniform();
            let r = rotation([s * q[0], s * q[1], 0.0]);
            let jr = right_jacobian([s * q[0], s * q[1], 0.0]);
            for j in 0..2 {
                let (mut hi, mut lo) = (q, q);
                hi[j] += e;
                lo[j] -= e;
                let (rh, rl) = (rotation([s * hi[0], s * hi[1], 0.0]), rotation([s * lo[0], s * lo[1], 0.0]));
                let mut dr = [[0.0; 3]; 3];
                for a in 0..3 {
                    for b in 0..3 {
                        dr[a][b] = (rh[a][b] - rl[a][b]) / (2.0 * e);
                    }
                }
                let rt = [[r[0][0], r[1][0], r[2][0]], [r[0][1], r[1][1], r[2][1]], [r[0][2], r[1][2], r[2][2]]];
                let omega_hat = mat_mul3(&rt, &dr);
                let omega = [omega_hat[2][1], omega_hat[0][2], omega_hat[1][0]];
                for i in 0..3 {
                    assert!((omega[i] - s * jr[i][j]).abs() < 1e-8, "q {q:?} s {s}: {omega:?}");
                }
            }
            // The rotation must carry the body z-axis onto the arc tangent d(position)/ds.
            let params = GrubParams::default();
            let (ph, pl) = (slice_position(&params, q, s + e), slice_position(&params, q, s - e));
            for i in 0..3 {
                let tangent = (ph[i] - pl[i]) / (2.0 * e * params.height);
                assert!((tangent - r[i][2]).abs() < 1e-8, "q {q:?} s {s}");
            }
        }
    }

    #[test]
    fn m_dot_minus_two_c_is_skew_symmetric() {
        let plant = Grub::default();
        let mut rng = Rng::new(4);
        let e = 1e-6;
        for q in probe_qs(&mut rng, 500) {
            let qd = random_qd(&mut rng);
            let hi = plant.mass_matrix([q[0] + e * qd[0], q[1] + e * qd[1]]);
            let lo = plant.mass_matrix([q[0] - e * qd[0], q[1] - e * qd[1]]);
            let c = plant.coriolis_matrix(q, qd);
            let mut n = [[0.0; 2]; 2];
            let mut m_dot = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    m_dot[i][j] = (hi[i][j] - lo[i][j]) / (2.0 * e);
                    n[i][j] = m_dot[i][j] - 2.0 * c[i][j];
                }
            }
            // Differencing M loses about eps·|M|/e, hence the floor for nearly straight poses where Ṁ is tiny.
            let scale = max_abs2(&m_dot).max(max_abs2(&c)).max(1e-2 * max_abs2(&hi));
            for i in 0..2 {
                assert!(n[i][i].abs() < 1e-7 * scale, "{q:?} {qd:?}: {n:?}");
            }
            assert!((n[0][1] + n[1][0]).abs() < 1e-7 * scale, "{q:?} {qd:?}: {n:?}");
        }
    }

    #[test]
    fn coriolis_force_matches_christoffel_symbols_of_the_mass_matrix() {
        let plant = Grub::default();
        let mut rng = Rng::new(5);
        let e = 1e-6;
        for q in probe_qs(&mut rng, 500) {
            let qd = random_qd(&mut rng);
            // dm[k] = ∂M/∂q_k by central differences.
            let mut dm = [[[0.0; 2]; 2]; 2];
            for (k, dmk) in dm.iter_mut().enumerate() {
                let (mut hi, mut lo) = (q, q);
                hi[k] += e;
                lo[k] -= e;
                let (mh, ml) = (plant.mass_matrix(hi), plant.mass_matrix(lo));
                for i in 0..2 {
                    for j in 0..2 {
                        dmk[i][j] = (mh[i][j] - ml[i][j]) / (2.0 * e);
                    }
                }
            }
            let mut expect = [0.0; 2];
            for (i, ei) in expect.iter_mut().enumerate() {
                for j in 0..2 {
                    for k in 0..2 {
                        let gamma = 0.5 * (dm[k][i][j] + dm[j][i][k] - dm[i][j][k]);
                        *ei += gamma * qd[j] * qd[k];
                    }
                }
            }
            let t = plant.terms(q[0] * q[0] + q[1] * q[1]);
            let force = Grub::coriolis_force(&t, q, qd);
            let c = plant.coriolis_matrix(q, qd);
            let m_scale = max_abs2(&plant.mass_matrix(q)) * (qd[0] * qd[0] + qd[1] * qd[1]);
            let scale = expect[0].abs().max(expect[1].abs()).max(1e-2 * m_scale);
            for i in 0..2 {
                let via_matrix = c[i][0] * qd[0] + c[i][1] * qd[1];
                assert!((force[i] - expect[i]).abs() < 1e-7 * scale, "{q:?} {qd:?}: {force:?} vs {expect:?}");
                assert!((via_matrix - expect[i]).abs() < 1e-7 * scale, "{q:?} {qd:?}: {c:?}");
            }
        }
    }

    #[test]
    fn series_and_closed_forms_agree_where_both_are_accurate() {
        let plant = Grub::default();
        let at_zero = plant.series_terms(0.0);
        let scale = [at_zero.b, at_zero.c, at_zero.b_rho, at_zero.c_rho, at_zero.v_rho].map(f64::abs);
        for i in 0..=40 {
            let phi = 1.0 + 1.3 * i as f64 / 40.0;
            let s = plant.series_terms(phi * phi);
            let c = plant.closed_terms(phi * phi);
            let pairs = [(s.b, c.b), (s.c, c.c), (s.b_rho, c.b_rho), (s.c_rho, c.c_rho), (s.v_rho, c.v_rho)];
            for (k, (x, y)) in pairs.into_iter().enumerate() {
                assert!((x - y).abs() < 1e-10 * scale[k], "φ {phi}, term {k}: series {x} closed {y}");
            }
        }
    }

    #[test]
    fn derivative_is_continuous_at_the_straight_pose_and_the_switch() {
        let plant = Grub::default();
        let cmd = [150.0, 90.0, 60.0, 240.0];
        let eval = |q: [f64; 2], qd: [f64; 2]| {
            let x = [210.0, 120.0, 80.0, 260.0, qd[0], qd[1], q[0], q[1]];
            let mut dx = [0.0; 8];
            plant.derivative(&x, &cmd, &mut dx);
            assert!(dx.iter().all(|v| v.is_finite()), "{q:?}: {dx:?}");
            dx
        };
        let close = |a: &[f64; 8], b: &[f64; 8], tol: f64| {
            let scale = a.iter().chain(b).fold(0.0_f64, |m, v| m.max(v.abs()));
            a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * scale)
        };
        let phi_s = RHO_SWITCH.sqrt();
        for qd in [[0.0, 0.0], [3.0, -4.5], [-6.0, 0.5]] {
            let zero = eval([0.0, 0.0], qd);
            for q in [[1e-9, 0.0], [-1e-9, 2e-9], [0.0, -3e-9], [7e-10, -7e-10]] {
                let near = eval(q, qd);
                assert!(close(&zero, &near, 1e-7), "at {q:?}, q̇ {qd:?}: {zero:?} vs {near:?}");
            }
            for dir in [[1.0, 0.0], [0.6, -0.8], [-0.28, 0.96]] {
                let below = eval([dir[0] * phi_s * (1.0 - 1e-12), dir[1] * phi_s * (1.0 - 1e-12)], qd);
                let above = eval([dir[0] * phi_s * (1.0 + 1e-12), dir[1] * phi_s * (1.0 + 1e-12)], qd);
                assert!(close(&below, &above, 1e-10), "switch along {dir:?}, q̇ {qd:?}: {below:?} vs {above:?}");
            }
        }
    }

    fn run(plant: &Grub, x: &mut [f64], cmd: &[f64], dt: f64, steps: usize, mut each: impl FnMut(&[f64])) {
        let mut rk = Rk4::new();
        for _ in 0..steps {
            rk.step(plant, x, cmd, dt, 1);
            each(x);
        }
    }

    #[test]
    fn energy_is_conserved_without_damping_or_torque() {
        let plant = Grub::new(GrubParams { damping: 0.0, alpha: 0.0, ..Default::default() });
        // Equal pressures give zero torque; the commands differ to show that α = 0 freezes the pressures.
        let cmd = [0.0, 275.0, 100.0, 50.0];
        // A swirling motion that stays away from φ = 0, and a planar one that passes through it every half period.
        for x0 in [[200.0, 200.0, 200.0, 200.0, 2.5, -4.0, 0.9, 0.4], [150.0, 150.0, 90.0, 90.0, 0.0, 0.0, -1.2, 0.9]] {
            let mut x = x0.to_vec();
            let e0 = energy(&plant, &x);
            let scale = e0 - potential(plant.params(), [0.0, 0.0]) + 1.0;
            let mut worst: f64 = 0.0;
            let mut min_phi = f64::INFINITY;
            run(&plant, &mut x, &cmd, 1e-4, 30_000, |x| {
                worst = worst.max((energy(&plant, x) - e0).abs());
                min_phi = min_phi.min((x[6] * x[6] + x[7] * x[7]).sqrt());
            });
            assert!(worst < 1e-10 * scale, "from {x0:?}: drift {worst} of {scale}");
            assert_eq!(&x[..4], &x0[..4]);
            if x0[4] == 0.0 {
                assert!(min_phi < 1e-2, "the planar run should pass the straight pose, came within {min_phi}");
            }
        }
        // With damping the same swirl must lose energy, so the check above has teeth.
        let damped = Grub::new(GrubParams { alpha: 0.0, ..Default::default() });
        let mut x = vec![200.0, 200.0, 200.0, 200.0, 2.5, -4.0, 0.9, 0.4];
        let e0 = energy(&damped, &x);
        run(&damped, &mut x, &cmd, 1e-4, 10_000, |_| {});
        assert!(energy(&damped, &x) < e0 - 0.1);
    }

    #[test]
    fn static_equilibrium_balances_stiffness_and_gravity_against_torque() {
        let plant = Grub::default();
        let p = plant.params().clone();
        for cmd in [[180.0, 100.0, 120.0, 160.0], [40.0, 200.0, 250.0, 120.0], [200.0, 200.0, 230.0, 210.0]] {
            let mut x = plant.default_state();
            run(&plant, &mut x, &cmd, 2e-3, 20_000, |_| {});
            let q = [x[6], x[7]];
            let tau = [p.torque_per_kpa * (cmd[0] - cmd[1]), p.torque_per_kpa * (cmd[2] - cmd[3])];
            let g = gravity_by_differences(&p, q);
            let scale = tau[0].abs().max(tau[1].abs());
            for i in 0..2 {
                assert!((x[i] - cmd[i]).abs() < 1e-9 * P_MAX && x[4 + i].abs() < 1e-9, "{cmd:?}: {x:?}");
                let residual = p.stiffness * q[i] + g[i] - tau[i];
                assert!(residual.abs() < 1e-8 * scale, "{cmd:?}: q {q:?}, residual {residual}");
            }
            // Gravity must matter at this tolerance, or the test would not check it.
            assert!(g[0].abs().max(g[1].abs()) > 1e-4 * scale);
        }
    }

    #[test]
    fn pressures_follow_commands_at_rate_alpha() {
        let plant = Grub::default();
        let x = [10.0, 100.0, 200.0, 275.0, 0.0, 0.0, 0.0, 0.0];
        let cmd = [275.0, 0.0, 200.0, 100.0];
        let mut dx = [0.0; 8];
        plant.derivative(&x, &cmd, &mut dx);
        for i in 0..4 {
            assert!((dx[i] - 2.856 * (cmd[i] - x[i])).abs() < 1e-12, "{dx:?}");
        }
        // Straight and at rest, the net torque alone accelerates the joint: q̈ = τ / M(0).
        let m0 = plant.mass_matrix([0.0, 0.0])[0][0];
        assert!((dx[4] - 0.15 * (10.0 - 100.0) / m0).abs() < 1e-9 * dx[4].abs());
        assert!((dx[5] - 0.15 * (200.0 - 275.0) / m0).abs() < 1e-9 * dx[5].abs());
        assert_eq!(&dx[6..], &[0.0, 0.0]);
    }

    #[test]
    fn signals_bounds_and_default_state_agree() {
        let plant = Grub::default();
        let b = plant.bounds();
        assert_eq!((plant.state_dim(), plant.input_dim()), (8, 4));
        assert_eq!((b.x_min.len(), b.x_max.len(), b.u_min.len(), b.u_max.len()), (8, 8, 4, 4));
        let x = plant.default_state();
        assert!((0..8).all(|i| b.x_min[i] <= x[i] && x[i] <= b.x_max[i]));
        let mut dx = [1.0; 8];
        plant.derivative(&x, &[200.0; 4], &mut dx);
        assert!(dx.iter().all(|v| *v == 0.0), "the default state is an equilibrium: {dx:?}");
    }

    /// Times the batched derivative; run with
    /// `cargo test --release -- --ignored --nocapture derivative_throughput`.
    #[test]
    #[ignore]
    fn derivative_throughput() {
        let plant = Grub::default();
        let mut rng = Rng::new(9);
        let rows = 600_000;
        let x = plant.sample_states(&mut rng, rows);
        let u = plant.sample_inputs(&mut rng, rows);
        let mut dx = vec![0.0; x.len()];
        plant.derivative(&x, &u, &mut dx);
        let start = std::time::Instant::now();
        let reps = 5;
        for _ in 0..reps {
            plant.derivative(&x, &u, &mut dx);
        }
        let per_row = start.elapsed().as_secs_f64() / (reps * rows) as f64;
        let checksum: f64 = dx.iter().sum();
        println!("grub derivative: {:.4} µs/row (checksum {checksum:e})", per_row * 1e6);
        // The data-generation workload: one RK4 step of 150,000 rows.
        let rows = 150_000;
        let mut x = plant.sample_states(&mut rng, rows);
        let u = plant.sample_inputs(&mut rng, rows);
        let mut rk = Rk4::new();
        rk.step(&plant, &mut x, &u, 0.01, 1);
        let start = std::time::Instant::now();
        rk.step(&plant, &mut x, &u, 0.01, 1);
        println!("grub RK4 step of {rows} rows: {:.2} ms", start.elapsed().as_secs_f64() * 1e3);
    }
}
