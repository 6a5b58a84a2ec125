//! Per-column normalization statistics (computed on the training split only) and their application.

use serde::{Deserialize, Serialize};

use crate::spec::Normalization;

/// `normalized = (value − offset) / scale`, column by column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub method: Normalization,
    pub offset: Vec<f64>,
    pub scale: Vec<f64>,
}

impl Normalizer {
    /// Statistics of a row-major `rows × cols` array.
    pub fn fit(method: Normalization, data: &[f32], cols: usize) -> Self {
        let rows = data.len() / cols.max(1);
        let mut offset = vec![0.0; cols];
        let mut scale = vec![1.0; cols];
        for c in 0..cols {
            let column = || data.iter().skip(c).step_by(cols).map(|&v| v as f64);
            let (o, s) = match method {
                Normalization::None => (0.0, 1.0),
                Normalization::Max => (0.0, column().fold(0.0, |m: f64, v| m.max(v.abs()))),
                Normalization::Standard => {
                    let mean = column().sum::<f64>() / rows.max(1) as f64;
                    let var = column().map(|v| (v - mean).powi(2)).sum::<f64>() / rows.max(1) as f64;
                    (mean, var.sqrt())
                }
                Normalization::MinMax => {
                    let (lo, hi) = column().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(v), h.max(v)));
                    ((hi + lo) / 2.0, (hi - lo) / 2.0)
                }
            };
            offset[c] = if o.is_finite() { o } else { 0.0 };
            // A constant column would divide by zero; leave its scale at 1.
            scale[c] = if s.is_finite() && s > 0.0 { s } else { 1.0 };
        }
        Self { method, offset, scale }
    }

    pub fn apply(&self, data: &mut [f32]) {
        let cols = self.scale.len();
        for row in data.chunks_exact_mut(cols) {
            for ((v, o), s) in row.iter_mut().zip(&self.offset).zip(&self.scale) {
                *v = ((*v as f64 - o) / s) as f32;
            }
        }
    }

    pub fn invert(&self, data: &mut [f32]) {
        let cols = self.scale.len();
        for row in data.chunks_exact_mut(cols) {
            for ((v, o), s) in row.iter_mut().zip(&self.offset).zip(&self.scale) {
                *v = (*v as f64 * s + o) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DATA: [f32; 8] = [1.0, -4.0, 3.0, 0.0, -2.0, 2.0, 6.0, 2.0]; // 4 rows × 2 columns

    #[test]
    fn max_standard_and_min_max_give_their_defining_properties() {
        let max = Normalizer::fit(Normalization::Max, &DATA, 2);
        assert_eq!(max.scale, vec![6.0, 4.0]);
        let std = Normalizer::fit(Normalization::Standard, &DATA, 2);
        let mut z = DATA;
        std.apply(&mut z);
        for c in 0..2 {
            let col: Vec<f64> = z.iter().skip(c).step_by(2).map(|&v| v as f64).collect();
            let mean = col.iter().sum::<f64>() / 4.0;
            let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 4.0;
            assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-5, "col {c}: {mean} {var}");
        }
        let mm = Normalizer::fit(Normalization::MinMax, &DATA, 2);
        let mut m = DATA;
        mm.apply(&mut m);
        let lo = m.iter().cloned().fold(f32::INFINITY, f32::min);
        let hi = m.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        assert!((lo + 1.0).abs() < 1e-6 && (hi - 1.0).abs() < 1e-6);
        let mut back = m;
        mm.invert(&mut back);
        for (a, b) in back.iter().zip(DATA) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn constant_columns_keep_unit_scale() {
        let n = Normalizer::fit(Normalization::Standard, &[5.0, 5.0, 5.0], 1);
        assert_eq!(n.scale, vec![1.0]);
        assert_eq!(n.offset, vec![5.0]);
    }
}
