//! Training losses per ensemble member, with PyTorch's definitions (and MoLDy's "cosine" loss).

use tch::{Kind, Tensor};

use crate::spec::LossMetric;

/// Per-member loss `[E]` of predictions `[E, B, O]` against targets `[E, B, O]`; `weights` `[O]` scale each output's
/// error terms (for `cosine`, its 1-norm part).
pub fn member_loss(metric: LossMetric, pred: &Tensor, target: &Tensor, weights: Option<&Tensor>) -> Tensor {
    let d = pred - target;
    let weigh = |t: Tensor| match weights {
        Some(w) => t * w,
        None => t,
    };
    let mean = |t: Tensor| t.mean_dim([1i64, 2].as_slice(), false, Kind::Float);
    match metric {
        LossMetric::Mse => mean(weigh(d.square())),
        LossMetric::Mae => mean(weigh(d.abs())),
        LossMetric::Rmse => (mean(weigh(d.square())) + 1e-6).sqrt(),
        LossMetric::SmoothL1 => {
            let ad = d.abs();
            let quadratic = d.square() * 0.5;
            let linear = &ad - 0.5;
            mean(weigh(quadratic.where_self(&ad.lt(1.0), &linear)))
        }
        LossMetric::Cosine => {
            // torch.linalg.norm(y − ŷ, ord=1) on a 2-D batch: the largest column sum of absolute errors.
            let norm1 =
                weigh(d.abs()).sum_dim_intlist([1i64].as_slice(), false, Kind::Float).amax([1i64].as_slice(), false);
            let cos = Tensor::cosine_similarity(pred, target, 2, 1e-8);
            let dissimilarity: Tensor = 1.0 - cos;
            norm1 + dissimilarity.sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32], shape: [i64; 3]) -> Tensor {
        Tensor::from_slice(v).view(shape)
    }

    #[test]
    fn losses_match_hand_computed_values() {
        // One member, batch of 2, 2 outputs; errors d = [[0.5, −2], [1, 0]].
        let pred = t(&[1.5, 0.0, 2.0, 1.0], [1, 2, 2]);
        let y = t(&[1.0, 2.0, 1.0, 1.0], [1, 2, 2]);
        let v = |m| member_loss(m, &pred, &y, None).double_value(&[0]);
        assert!((v(LossMetric::Mse) - (0.25 + 4.0 + 1.0) / 4.0).abs() < 1e-6);
        assert!((v(LossMetric::Mae) - 3.5 / 4.0).abs() < 1e-6);
        assert!((v(LossMetric::Rmse) - (5.25f64 / 4.0 + 1e-6).sqrt()).abs() < 1e-6);
        // Huber β = 1: 0.5·0.25, 2 − 0.5, 0.5·1 … |1| is not < 1 so linear: 1 − 0.5; 0.
        assert!((v(LossMetric::SmoothL1) - (0.125 + 1.5 + 0.5 + 0.0) / 4.0).abs() < 1e-6);
        // Column sums of |d|: [1.5, 2] → 2. Cosines: row 1 (1.5·1 + 0·2)/(1.5·√5), row 2 (2 + 1)/(√5·√2).
        let c1 = 1.5 / (1.5 * 5f64.sqrt());
        let c2 = 3.0 / (5f64.sqrt() * 2f64.sqrt());
        assert!((v(LossMetric::Cosine) - (2.0 + (1.0 - c1) + (1.0 - c2))).abs() < 1e-5);
    }

    #[test]
    fn losses_are_per_member_and_weights_scale_outputs() {
        let pred = t(&[1.0, 1.0, 3.0, 3.0], [2, 1, 2]);
        let y = t(&[0.0, 0.0, 0.0, 0.0], [2, 1, 2]);
        let l = member_loss(LossMetric::Mse, &pred, &y, None);
        assert_eq!(Vec::<f32>::try_from(&l).unwrap(), vec![1.0, 9.0]);
        let w = Tensor::from_slice(&[1.0f32, 0.0]);
        let lw = member_loss(LossMetric::Mae, &pred, &y, Some(&w));
        assert_eq!(Vec::<f32>::try_from(&lw).unwrap(), vec![0.5, 1.5]);
    }
}
