//! Open-loop prediction validation (paper Fig. 8): from an initial state and a command sequence, roll every member
//! forward on its own predictions and compare with the truth (angles that wrap, on the circle).

use tch::{Device, Kind, Tensor};

use super::learned::LearnedModel;

/// Per-member results of one open-loop rollout.
#[derive(Debug, Clone)]
pub struct OpenLoop {
    /// IAE per member and state: Σ over steps of |x̂ − x| (no dt factor, as the paper sums).
    pub iae: Vec<Vec<f64>>,
    pub total: Vec<f64>,
    /// Each member's predicted states, (steps + 1) × nx row-major, starting with x0.
    pub rollouts: Vec<Vec<f32>>,
}

/// Rolls all members of `model` from `x0` under `commands` (steps × nu) against `truth` ((steps + 1) × nx).
pub fn open_loop(model: &LearnedModel, x0: &[f64], commands: &[f64], truth: &[f64]) -> OpenLoop {
    let (e, nx, nu) = (model.members(), model.state_dim, model.input_dim);
    let steps = commands.len() / nu;
    let device = model.device();
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut x =
        Tensor::from_slice(&f32s(x0)).view([1, 1, nx as i64]).expand([e as i64, 1, nx as i64], false).to_device(device);
    let u_all = Tensor::from_slice(&f32s(commands)).view([steps as i64, 1, 1, nu as i64]).to_device(device);
    let mut states = vec![x.shallow_clone()];
    for t in 0..steps {
        let u = u_all.get(t as i64).expand([e as i64, 1, nu as i64], false);
        // The truth stops at the joint limits; so does the rollout.
        x = model.clamp_state(&model.step(&x, &u));
        states.push(x.shallow_clone());
    }
    // [steps + 1, E, nx] on the host in one copy.
    let all = Tensor::stack(&states, 0).view([(steps + 1) as i64, e as i64, nx as i64]).to_device(Device::Cpu);
    let truth_t = Tensor::from_slice(&f32s(truth)).view([(steps + 1) as i64, 1, nx as i64]);
    let mut diff = (&all - truth_t).to_kind(Kind::Double);
    let wraps = &model.cards[0].wraps;
    if wraps.iter().any(|&w| w) {
        // An angle that wraps is off by the short way round the circle.
        use std::f64::consts::{PI, TAU};
        let mask = Tensor::from_slice(&wraps.iter().map(|&w| f64::from(u8::from(w))).collect::<Vec<_>>());
        let wrapped = (&diff + PI).remainder(TAU) - PI;
        diff = &wrapped * &mask + &diff * (1.0 - &mask);
    }
    let err = diff.abs().sum_dim_intlist([0i64].as_slice(), false, Kind::Double);
    let iae: Vec<Vec<f64>> = Vec::<Vec<f64>>::try_from(&err).expect("IAE converts");
    let total = iae.iter().map(|r| r.iter().sum()).collect();
    let all = all.permute([1, 0, 2]).contiguous();
    let rollouts =
        (0..e).map(|k| Vec::<f32>::try_from(&all.get(k as i64).flatten(0, -1)).expect("rollout converts")).collect();
    OpenLoop { iae, total, rollouts }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelCard, Network};
    use crate::spec::Activation;

    /// A two-member model whose network outputs zero (member 0) or a constant Δx of 0.5 (member 1).
    fn model() -> LearnedModel {
        model_with(|_| {})
    }

    /// `model()` with every card edited by `edit` first.
    fn model_with(edit: impl Fn(&mut ModelCard)) -> LearnedModel {
        let zeros = |s: &[i64]| Tensor::zeros(s, (Kind::Float, Device::Cpu));
        let w = vec![zeros(&[2, 3, 4]), zeros(&[2, 4, 2])];
        let b = vec![zeros(&[2, 1, 4]), Tensor::from_slice(&[0.0f32, 0.0, 0.5, 0.5]).view([2, 1, 2])];
        let net = Network::from_tensors(vec![3, 4, 2], Activation::Relu, 0.0, w, b);
        let card = |seed| ModelCard {
            dt: 0.1,
            plant: "t".into(),
            state_names: vec!["a".into(), "b".into()],
            input_names: vec!["u".into()],
            x_min: vec![-100.0, -2.0],
            x_max: vec![100.0, 2.0],
            seed,
            ..ModelCard::for_test(&[3, 4, 2])
        };
        let mut cards = vec![card(0), card(1)];
        cards.iter_mut().for_each(&edit);
        LearnedModel::new(net, cards).unwrap()
    }

    #[test]
    fn iae_sums_absolute_errors_against_the_truth_and_rollouts_stop_at_bounds() {
        let m = model();
        let x0 = [1.0, 0.0];
        let commands = [0.0; 4];
        // Truth moves by +1 per step in `a` and stays at 0 in `b`.
        let truth = [1.0, 0.0, 2.0, 0.0, 3.0, 0.0, 4.0, 0.0, 5.0, 0.0];
        let ol = open_loop(&m, &x0, &commands, &truth);
        // Member 0 holds x0: errors in `a` are 0, 1, 2, 3, 4.
        assert_eq!(ol.iae[0], vec![10.0, 0.0]);
        // Member 1 moves by 0.5: errors in `a` 0, .5, 1, 1.5, 2; `b` climbs 0.5 per step but stops at 2.
        assert_eq!(ol.iae[1], vec![5.0, 0.5 + 1.0 + 1.5 + 2.0]);
        assert_eq!(ol.total[1], 10.0);
        assert_eq!(ol.rollouts[1][8..10], [3.0, 2.0]);
    }

    #[test]
    fn wrapped_angles_are_compared_the_short_way_round() {
        use std::f64::consts::PI;
        let m = model_with(|c| {
            c.wraps = vec![false, true];
            c.x_min = vec![-100.0, -10.0];
            c.x_max = vec![100.0, 10.0];
        });
        // Member 1 moves `b` by 0.5 per step; the truth of `b` is that motion wrapped into [−π, π).
        let b: Vec<f64> = (0..9).map(|k| crate::plant::wrap_angle(3.0 + 0.5 * k as f64)).collect();
        let truth: Vec<f64> = b.iter().flat_map(|&v| [0.0, v]).collect();
        let ol = open_loop(&m, &[0.0, 3.0], &[0.0; 8], &truth);
        // Unwrapped, member 1's `b` (3, 3.5, … 7) would be off by 2π after the wrap; on the circle it is exact.
        assert!(ol.iae[1][1] < 1e-4, "{:?}", ol.iae[1]);
        assert!(b.iter().any(|&v| v < 0.0) && PI < 7.0);
    }
}
