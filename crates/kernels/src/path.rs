//! The SIMD paths a kernel can run on, as values that only detection makes, and the one dispatch that runs a
//! kernel's generic body on one of them.
//!
//! Each kernel is written once, generic over [`Lanes`] (pulp's `Simd` plus two facts pulp does not state), and run
//! through [`SimdPath::run`], which calls pulp's `vectorize`: the body is compiled inside a function with the path's
//! target features enabled. A [`SimdPath`] exists only where its features were detected and `MOLDY_ISA` allows them, so
//! a kernel cannot reach an instruction the CPU lacks.

use pulp::{NullaryFnOnce, Simd};

use crate::isa::{cap, Level};

/// What the kernels need of a SIMD path beyond pulp's `Simd`.
pub trait Lanes: Simd {
    /// The path's name, as the bench tables and the skip log print it.
    const NAME: &'static str;
    /// Whether `mul_add_e_f32s` is one hardware instruction. pulp's portable types compute a fused multiply-add in
    /// software, which is many times slower than a product and a sum; the kernels use the latter there.
    const HARDWARE_FMA: bool;
    /// Whether `max_f32s(a, b)` propagates a NaN `b` (x86 returns its second operand, NEON returns NaN); pulp's
    /// portable max follows `f32::max`, which drops it.
    const MAX_KEEPS_NAN: bool;
}

impl Lanes for pulp::Scalar128b {
    const NAME: &'static str = "portable";
    const HARDWARE_FMA: bool = false;
    const MAX_KEEPS_NAN: bool = false;
}

#[cfg(target_arch = "x86_64")]
impl Lanes for pulp::x86::V3 {
    const NAME: &'static str = "avx2";
    const HARDWARE_FMA: bool = true;
    const MAX_KEEPS_NAN: bool = true;
}

#[cfg(target_arch = "x86_64")]
impl Lanes for pulp::x86::V4 {
    const NAME: &'static str = "avx512";
    const HARDWARE_FMA: bool = true;
    const MAX_KEEPS_NAN: bool = true;
}

#[cfg(target_arch = "aarch64")]
impl Lanes for pulp::aarch64::Neon {
    const NAME: &'static str = "neon";
    const HARDWARE_FMA: bool = true;
    const MAX_KEEPS_NAN: bool = true;
}

/// A kernel's body, generic over the path it runs on. `run` must be `#[inline(always)]`, and so must everything
/// it calls in its loops: that is what compiles them with the path's features.
pub trait Kernel {
    type Output;
    fn run<S: Lanes>(self, simd: S) -> Self::Output;
}

/// A SIMD path this process may use.
#[derive(Clone, Copy, Debug)]
pub enum SimdPath {
    /// 4 lanes in plain Rust (pulp's `Scalar128b`): any CPU.
    Portable(pulp::Scalar128b),
    /// 8 lanes, AVX2 + FMA (x86-64-v3).
    #[cfg(target_arch = "x86_64")]
    Avx2(pulp::x86::V3),
    /// 16 lanes, AVX-512 F/BW/CD/DQ/VL (x86-64-v4).
    #[cfg(target_arch = "x86_64")]
    Avx512(pulp::x86::V4),
    /// 4 lanes, aarch64 NEON.
    #[cfg(target_arch = "aarch64")]
    Neon(pulp::aarch64::Neon),
}

/// Runs `kernel` on `simd` inside pulp's target-feature wrapper.
struct Call<K, S> {
    kernel: K,
    simd: S,
}

impl<K: Kernel, S: Lanes> NullaryFnOnce for Call<K, S> {
    type Output = K::Output;
    #[inline(always)]
    fn call(self) -> K::Output {
        self.kernel.run(self.simd)
    }
}

impl SimdPath {
    /// Every path this process may use under `MOLDY_ISA`, widest first; the portable one is always last.
    pub fn all() -> Vec<SimdPath> {
        SimdPath::all_under(cap())
    }

    /// Every path usable under `cap`, widest first.
    pub fn all_under(cap: Level) -> Vec<SimdPath> {
        let mut paths = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if cap >= Level::Avx512 {
                if let Some(v4) = pulp::x86::V4::try_new() {
                    paths.push(SimdPath::Avx512(v4));
                }
            }
            if cap >= Level::Avx2 {
                if let Some(v3) = pulp::x86::V3::try_new() {
                    paths.push(SimdPath::Avx2(v3));
                }
            }
        }
        #[cfg(target_arch = "aarch64")]
        {
            if cap >= Level::Avx2 {
                if let Some(neon) = pulp::aarch64::Neon::try_new() {
                    paths.push(SimdPath::Neon(neon));
                }
            }
        }
        paths.push(SimdPath::Portable(pulp::Scalar128b));
        paths
    }

    /// The widest path this process may use.
    pub fn best() -> SimdPath {
        SimdPath::all()[0]
    }

    /// The path's name: `avx512`, `avx2`, `neon` or `portable`.
    pub fn name(self) -> &'static str {
        self.run(Name)
    }

    /// f32 lanes per register.
    pub fn lanes(self) -> usize {
        self.run(LaneCount)
    }

    /// Vector registers: what a kernel's register tiles are sized for (16 on AVX2 and the portable path, 32 on
    /// AVX-512 and NEON).
    pub fn registers(self) -> usize {
        self.run(RegisterCount)
    }

    /// Runs `kernel`'s body compiled for this path.
    #[inline]
    pub fn run<K: Kernel>(self, kernel: K) -> K::Output {
        match self {
            SimdPath::Portable(simd) => kernel.run(simd),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2(simd) => simd.vectorize(Call { kernel, simd }),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512(simd) => simd.vectorize(Call { kernel, simd }),
            #[cfg(target_arch = "aarch64")]
            SimdPath::Neon(simd) => simd.vectorize(Call { kernel, simd }),
        }
    }
}

impl std::fmt::Display for SimdPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

struct Name;

impl Kernel for Name {
    type Output = &'static str;
    #[inline(always)]
    fn run<S: Lanes>(self, _: S) -> &'static str {
        S::NAME
    }
}

struct LaneCount;

impl Kernel for LaneCount {
    type Output = usize;
    #[inline(always)]
    fn run<S: Lanes>(self, _: S) -> usize {
        S::F32_LANES
    }
}

struct RegisterCount;

impl Kernel for RegisterCount {
    type Output = usize;
    #[inline(always)]
    fn run<S: Lanes>(self, _: S) -> usize {
        S::REGISTER_COUNT
    }
}

/// `a · b + c`: one fused instruction where the path has one, a product and a sum where pulp would emulate it.
#[inline(always)]
pub fn fma<S: Lanes>(s: S, a: S::f32s, b: S::f32s, c: S::f32s) -> S::f32s {
    if S::HARDWARE_FMA {
        s.mul_add_e_f32s(a, b, c)
    } else {
        s.add_f32s(s.mul_f32s(a, b), c)
    }
}

/// `max(a, v)` that returns NaN when `v` is NaN, as libtorch's activations do.
#[inline(always)]
pub fn max_keep_nan<S: Lanes>(s: S, a: S::f32s, v: S::f32s) -> S::f32s {
    if S::MAX_KEEPS_NAN {
        s.max_f32s(a, v)
    } else {
        s.select_f32s(s.greater_than_f32s(a, v), a, v)
    }
}

/// `min(a, v)`, NaN in `v` kept as in [`max_keep_nan`].
#[inline(always)]
pub fn min_keep_nan<S: Lanes>(s: S, a: S::f32s, v: S::f32s) -> S::f32s {
    if S::MAX_KEEPS_NAN {
        s.min_f32s(a, v)
    } else {
        s.select_f32s(s.less_than_f32s(a, v), a, v)
    }
}

/// Floats between 64-byte boundaries: a cache line, and the widest register.
const LINE: usize = 16;

/// The part of `buffer` that starts on a 64-byte boundary, `len` floats long: a register's load or store there never
/// splits across two cache lines (which halves a core's load rate). `buffer` needs `len + 15` floats.
pub fn aligned_mut(buffer: &mut [f32], len: usize) -> &mut [f32] {
    let start = start(buffer, len);
    &mut buffer[start..start + len]
}

/// Where [`aligned`] starts in `buffer`: the first 64-byte boundary, or as near as a short buffer allows (then
/// the slice is unaligned, never out of bounds).
fn start(buffer: &[f32], len: usize) -> usize {
    buffer.as_ptr().align_offset(LINE * 4).min(LINE - 1).min(buffer.len().saturating_sub(len))
}

/// [`aligned_mut`] for reading.
pub fn aligned(buffer: &[f32], len: usize) -> &[f32] {
    let start = start(buffer, len);
    &buffer[start..start + len]
}

/// Floats of a buffer that [`aligned`] can take `len` floats from.
pub const fn aligned_len(len: usize) -> usize {
    len + LINE - 1
}

/// An owned f32 buffer whose contents start on a 64-byte boundary.
#[derive(Debug)]
pub struct Aligned {
    buffer: Vec<f32>,
    len: usize,
}

impl Aligned {
    pub fn from_slice(values: &[f32]) -> Aligned {
        let mut a = Aligned { buffer: vec![0.0; aligned_len(values.len())], len: values.len() };
        aligned_mut(&mut a.buffer, a.len).copy_from_slice(values);
        a
    }

    pub fn zeros(len: usize) -> Aligned {
        Aligned { buffer: vec![0.0; aligned_len(len)], len }
    }

    pub fn as_slice(&self) -> &[f32] {
        aligned(&self.buffer, self.len)
    }

    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        aligned_mut(&mut self.buffer, self.len)
    }
}

impl Clone for Aligned {
    /// A copy allocates anew, so it finds its own boundary.
    fn clone(&self) -> Aligned {
        Aligned::from_slice(self.as_slice())
    }
}

/// The lanes of `v` (a plain store: pulp's partial stores dispatch on the length at run time).
#[inline(always)]
pub fn to_array<S: Lanes>(_: S, v: S::f32s) -> [f32; 16] {
    let mut out = [0.0f32; 16];
    S::as_mut_simd_f32s(&mut out[..S::F32_LANES]).0[0] = v;
    out
}

/// A register from the first lanes of `values` (at most 16), by a plain load.
#[inline(always)]
pub fn from_array<S: Lanes>(_: S, values: &[f32; 16]) -> S::f32s {
    S::as_simd_f32s(&values[..S::F32_LANES]).0[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paths_are_the_capped_features_widest_first_and_portable_is_always_there() {
        let all = SimdPath::all();
        assert_eq!(all.last().map(|p| p.name()), Some("portable"));
        let lanes: Vec<usize> = all.iter().map(|p| p.lanes()).collect();
        assert!(lanes.windows(2).all(|w| w[0] >= w[1]), "{lanes:?}");
        assert_eq!(SimdPath::all_under(Level::Portable).len(), 1);
        let usable = crate::isa::usable();
        #[cfg(target_arch = "x86_64")]
        {
            assert_eq!(all.iter().any(|p| p.name() == "avx512"), usable.avx512f, "{all:?}");
            assert_eq!(all.iter().any(|p| p.name() == "avx2"), usable.avx2_fma, "{all:?}");
        }
        #[cfg(target_arch = "aarch64")]
        assert_eq!(all.iter().any(|p| p.name() == "neon"), usable.neon, "{all:?}");
        let _ = usable;
        assert_eq!(SimdPath::best().name(), all[0].name());
    }

    struct Extremes<'a>(&'a mut Vec<[f32; 4]>);

    impl Kernel for Extremes<'_> {
        type Output = ();
        fn run<S: Lanes>(self, s: S) {
            let (nan, one) = (s.splat_f32s(f32::NAN), s.splat_f32s(1.0));
            let lane0 = |v: S::f32s| to_array(s, v)[0];
            self.0.push([
                lane0(max_keep_nan(s, one, nan)),
                lane0(min_keep_nan(s, one, nan)),
                lane0(max_keep_nan(s, one, s.splat_f32s(2.0))),
                lane0(min_keep_nan(s, one, s.splat_f32s(2.0))),
            ]);
        }
    }

    #[test]
    fn max_and_min_keep_a_nan_value_and_order_numbers_on_every_path() {
        for path in crate::testing::paths("path::max_and_min_keep_a_nan_value") {
            let mut got = Vec::new();
            path.run(Extremes(&mut got));
            let [max_nan, min_nan, max, min] = got[0];
            assert!(max_nan.is_nan() && min_nan.is_nan(), "{path}: {:?}", got[0]);
            assert_eq!((max, min), (2.0, 1.0), "{path}");
        }
    }

    #[test]
    fn a_short_or_empty_buffer_gives_a_slice_not_a_panic() {
        assert!(aligned(&[], 0).is_empty());
        assert_eq!(aligned(&[1.0, 2.0], 2), &[1.0, 2.0]);
        assert!(Aligned::zeros(0).as_slice().is_empty());
    }

    #[test]
    fn aligned_buffers_start_on_a_line_and_keep_their_values_when_cloned() {
        for len in [0, 1, 17, 1000] {
            let values: Vec<f32> = (0..len).map(|i| i as f32).collect();
            let a = Aligned::from_slice(&values);
            assert_eq!(a.as_slice(), &values[..]);
            assert_eq!(a.as_slice().as_ptr() as usize % 64, 0);
            let b = a.clone();
            assert_eq!(b.as_slice(), &values[..]);
            assert_eq!(b.as_slice().as_ptr() as usize % 64, 0);
            let mut raw = vec![0.0f32; aligned_len(len) + 3];
            for skip in 0..4 {
                assert_eq!(aligned_mut(&mut raw[skip..], len).as_ptr() as usize % 64, 0);
            }
        }
    }
}
