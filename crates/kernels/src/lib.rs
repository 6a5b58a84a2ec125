//! moldy's CPU kernels, free of libtorch so that they build, test and benchmark alone and for other targets.
//!
//! - [`isa`]: which optional instruction sets this process may use (`MOLDY_ISA` caps them), as tokens.
//! - [`path`]: the SIMD paths (AVX-512, AVX2 + FMA, NEON, portable) and the one dispatch onto them.
//! - [`math`], [`shallow`], [`dense`], [`rollout`], [`peak`]: the kernels, each written once over the paths.
//! - [`sys`]: the two C library calls moldy makes (malloc's thresholds, `_exit`), behind safe functions.
//!
//! Every kernel is constructed from a detected [`SimdPath`] (or the `Avx512Fp16` token), so none can run on a CPU that
//! lacks its instructions. The `unsafe` left is the fp16 rollout's intrinsics, which pulp does not cover, and `sys`.

pub mod dense;
pub mod isa;
pub mod math;
pub mod path;
pub mod peak;
pub mod rollout;
pub mod shallow;
pub mod sys;

pub use path::SimdPath;

/// A hidden layer's activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Relu,
    /// Negative slope [`LEAKY_RELU_SLOPE`].
    LeakyRelu,
    Tanh,
    Sigmoid,
}

/// One line on the path the kernels run on and the features behind it, e.g. `avx512 path; avx2+fma avx512 (all
/// this CPU has)`: for `moldy doctor`, the bench tables and each run's record.
pub fn summary() -> String {
    format!("{} path; {}", SimdPath::best(), isa::summary())
}

/// Leaky ReLU's slope below zero (PyTorch's default).
pub const LEAKY_RELU_SLOPE: f32 = 0.01;

/// Test helpers: every path a test must cover, and a loud skip of those it cannot.
pub mod testing {
    use crate::isa::{cap, testing::skipped, Level};
    use crate::path::SimdPath;

    /// Every path this process may run, for `test` to cover; each path of this architecture that is missing is
    /// recorded as a skip (the CPU lacks it, or `MOLDY_ISA` leaves it out).
    pub fn paths(test: &str) -> Vec<SimdPath> {
        let all = SimdPath::all();
        let on_cpu = SimdPath::all_under(Level::Native);
        let has = |paths: &[SimdPath], name: &str| paths.iter().any(|p| p.name() == name);
        let known: &[&str] = if cfg!(target_arch = "x86_64") {
            &["avx512", "avx2"]
        } else if cfg!(target_arch = "aarch64") {
            &["neon"]
        } else {
            &[]
        };
        for &name in known {
            if !has(&all, name) {
                let why = if has(&on_cpu, name) {
                    format!("this CPU has {name}, but {}={} leaves it out", crate::isa::ENV, cap().name())
                } else {
                    format!("this CPU lacks {name}")
                };
                skipped(&format!("{test} [{name}]"), &why);
            }
        }
        all
    }
}

/// What the kernels' tests share: a deterministic generator and the activations in f64.
#[cfg(test)]
pub(crate) mod fixtures {
    use crate::{Activation, LEAKY_RELU_SLOPE};

    /// A small deterministic generator (the crate has no dependencies to draw from).
    pub struct Lcg(pub u64);

    impl Lcg {
        /// Uniform in [-1, 1).
        pub fn next(&mut self) -> f32 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        }

        pub fn vec(&mut self, len: usize, scale: f32) -> Vec<f32> {
            (0..len).map(|_| scale * self.next()).collect()
        }
    }

    /// The activation in f64, by its definition.
    pub fn act(a: Activation, v: f64) -> f64 {
        match a {
            Activation::Relu => v.max(0.0),
            Activation::LeakyRelu => {
                if v > 0.0 {
                    v
                } else {
                    LEAKY_RELU_SLOPE as f64 * v
                }
            }
            Activation::Tanh => v.tanh(),
            Activation::Sigmoid => 1.0 / (1.0 + (-v).exp()),
        }
    }
}
