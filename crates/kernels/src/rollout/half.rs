//! The fp16 rollout block on AVX512-FP16: the network on 32 candidates per register, states, normalization and
//! output sums in f32. pulp has no fp16 arithmetic, so this body is written in the intrinsics; its f32 parts are
//! the generic ones, run on pulp's AVX-512 path.

use std::arch::x86_64::*;

use pulp::bytemuck::cast;
use pulp::x86::V4;

use super::{activate, commands, gather, normalize, Block, FusedMlp, Member, LEAKY_RELU, RELU, SIGMOID, TANH};
use crate::isa::Avx512Fp16;
use crate::path::to_array;
use crate::Activation;

/// Hidden units whose fp16 output contributions are summed in fp16 before joining an f32 sum: fp16 keeps 11
/// significant bits, so long fp16 sums would lose the small Δx among the large terms.
const HALF_FLUSH: usize = 32;

/// f32 candidates per register.
const LANES: usize = 16;

/// pulp's AVX-512 path, which every `Avx512Fp16` token implies (its detection checks both).
fn v4(token: Avx512Fp16) -> V4 {
    V4::try_new().unwrap_or_else(|| unreachable!("{token:?} is only made where pulp's AVX-512 path was detected"))
}

/// fp16 bit patterns of `v`, rounded to nearest even.
pub(super) fn f16_bits(token: Avx512Fp16, v: &[f32]) -> Vec<u16> {
    let _ = token;
    #[target_feature(enable = "f16c")]
    fn one(x: f32) -> u16 {
        _mm_extract_epi16::<0>(_mm_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(_mm_set_ss(x))) as u16
    }
    // SAFETY: an `Avx512Fp16` token only exists where F16C was detected.
    v.iter().map(|&x| unsafe { one(x) }).collect()
}

/// Runs `block_half` for the model's padded widths and activation.
pub(super) fn block(token: Avx512Fp16, k: &FusedMlp, m: &Member, b: &Block, out: &mut [f32]) {
    let simd = v4(token);
    macro_rules! go {
        ($x:literal, $u:literal) => {
            // SAFETY: the token proves AVX512-FP16 with AVX-512 F, BW, DQ and VL, all `block_half` needs.
            unsafe {
                match k.activation {
                    Activation::Relu => block_half::<$x, $u, RELU>(simd, k, m, b, out),
                    Activation::LeakyRelu => block_half::<$x, $u, LEAKY_RELU>(simd, k, m, b, out),
                    Activation::Tanh => block_half::<$x, $u, TANH>(simd, k, m, b, out),
                    Activation::Sigmoid => block_half::<$x, $u, SIGMOID>(simd, k, m, b, out),
                }
            }
        };
    }
    macro_rules! commands {
        ($x:literal) => {
            match k.u_pad {
                1 => go!($x, 1),
                2 => go!($x, 2),
                4 => go!($x, 4),
                _ => go!($x, 8),
            }
        };
    }
    match k.x_pad {
        2 => commands!(2),
        4 => commands!(4),
        _ => commands!(8),
    }
}

/// 32 f32 lanes (two registers) → one fp16 register.
#[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
fn to_half(lo: __m512, hi: __m512) -> __m512h {
    let (lo, hi) = (_mm256_castph_ps(_mm512_cvtxps_ph(lo)), _mm256_castph_ps(_mm512_cvtxps_ph(hi)));
    _mm512_castps_ph(_mm512_insertf32x8(_mm512_castps256_ps512(lo), hi, 1))
}

/// One fp16 register → its 32 lanes as two f32 registers.
#[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
fn to_single(v: __m512h) -> [__m512; 2] {
    let hi = _mm256_castps_ph(_mm512_extractf32x8_ps(_mm512_castph_ps(v), 1));
    [_mm512_cvtxph_ps(_mm512_castph512_ph256(v)), _mm512_cvtxph_ps(hi)]
}

#[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
fn splat(bits: u16) -> __m512h {
    _mm512_castsi512_ph(_mm512_set1_epi16(bits as i16))
}

/// The f32 activation, through pulp's AVX-512 path (`__m512` and its f32x16 are the same 64 bytes).
#[inline]
#[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
fn f32_activate<const ACT: u8>(s: V4, v: __m512) -> __m512 {
    cast(activate::<V4, ACT>(s, cast(v)))
}

/// The network in fp16 on 32 candidates: states, normalization and the output sums in f32, the hidden layer and
/// the products in fp16, output contributions summed in fp16 over `HALF_FLUSH` hidden units.
///
/// # Safety
/// The CPU must have AVX512-FP16 and AVX-512 F, BW, DQ and VL (an `Avx512Fp16` token proves it).
#[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn block_half<const X: usize, const U: usize, const ACT: u8>(
    s: V4,
    k: &FusedMlp,
    m: &Member,
    b: &Block,
    out: &mut [f32],
) {
    let (nx, rows, h) = (k.nx, b.rows, b.h);
    let w = m.half.as_ref().expect("fp16 weights are packed for the fp16 kernel");
    let zero = _mm512_setzero_ps();
    let zero_h = _mm512_setzero_ph();
    let slope_f32 = _mm512_set1_ps(crate::LEAKY_RELU_SLOPE);
    let slope = to_half(slope_f32, slope_f32);
    // Lane r of half c is candidate 16 c + r.
    let mut x = [[zero; 2]; X];
    for (i, xi) in x.iter_mut().enumerate().take(nx) {
        for (c, half) in xi.iter_mut().enumerate() {
            *half = cast(gather(s, c * LANES, rows, b.x0, nx, i));
        }
    }
    let (wx, _) = w.wx.as_chunks::<X>();
    let (wu, _) = w.wu.as_chunks::<U>();
    let (w2, _) = w.w2.as_chunks::<X>();
    let mut fixed = vec![zero_h; k.widths[0]];
    for t in 0..h {
        if t < b.u_steps {
            let (lo, hi) = (commands::<V4, U>(s, k, m, b, 0, t), commands::<V4, U>(s, k, m, b, LANES, t));
            let mut inp = [zero_h; U];
            for i in 0..U {
                inp[i] = to_half(cast(lo[i]), cast(hi[i]));
            }
            for ((c, wj), &bj) in fixed.iter_mut().zip(wu).zip(&w.b1) {
                let mut a = splat(bj);
                for i in 0..U {
                    a = _mm512_fmadd_ph(inp[i], splat(wj[i]), a);
                }
                *c = a;
            }
        }
        let mut inp = [zero_h; X];
        for i in 0..nx {
            let (lo, hi) = (normalize(s, m, cast(x[i][0]), i), normalize(s, m, cast(x[i][1]), i));
            inp[i] = to_half(cast(lo), cast(hi));
        }
        let mut sum = [[zero; 2]; X];
        for ((fixed, wj), wo) in fixed.chunks(HALF_FLUSH).zip(wx.chunks(HALF_FLUSH)).zip(w2.chunks(HALF_FLUSH)) {
            let mut acc = [zero_h; X];
            for ((&c, wj), wo) in fixed.iter().zip(wj).zip(wo) {
                let (mut a, mut t) = (c, zero_h);
                for i in (0..X).step_by(2) {
                    a = _mm512_fmadd_ph(inp[i], splat(wj[i]), a);
                    t = _mm512_fmadd_ph(inp[i + 1], splat(wj[i + 1]), t);
                }
                let v = _mm512_add_ph(a, t);
                let hv = match ACT {
                    RELU => _mm512_max_ph(zero_h, v),
                    LEAKY_RELU => _mm512_max_ph(_mm512_mul_ph(v, slope), v),
                    // tanh and sigmoid in f32: fp16 has no exponent range for their polynomials.
                    _ => {
                        let [lo, hi] = to_single(v);
                        to_half(f32_activate::<ACT>(s, lo), f32_activate::<ACT>(s, hi))
                    }
                };
                for o in 0..X {
                    acc[o] = _mm512_fmadd_ph(hv, splat(wo[o]), acc[o]);
                }
            }
            for o in 0..nx {
                let [lo, hi] = to_single(acc[o]);
                sum[o] = [_mm512_add_ps(sum[o][0], lo), _mm512_add_ps(sum[o][1], hi)];
            }
        }
        for o in 0..nx {
            for c in 0..2 {
                x[o][c] = cast(super::next_state(s, k, m, cast(x[o][c]), cast(sum[o][c]), o));
                for (r, v) in to_array(s, cast(x[o][c])).iter().enumerate() {
                    let row = c * LANES + r;
                    if row < rows {
                        out[(row * h + t) * nx + o] = *v;
                    }
                }
            }
        }
    }
}
