//! The `study` rows: the default loss study's own small shapes, trained and controlled on moldy's kernels and on
//! libtorch.

use crate::plant::{Grub, Plant};

use super::fixtures::{grub_model, random_grub_dataset};
use super::table::Measurement;
use super::timing::time_groups;
use super::train::{epoch_seconds, train_engine};

/// The default loss study's own shapes, small and tanh (its tuning picks tanh): 20 seeds of 12 → 128 → 8 on
/// 24,000 rows in batches of 256, and NEMPC at its settings (P = 200, 100 parents, 40 strangers, H = 20) with 20
/// models of one and of two hidden layers of 128 in lock-step, each on moldy's kernels and on libtorch.
pub(super) fn study(quick: bool) -> Vec<Measurement> {
    use crate::control::{LearnedRollout, Nempc, Reference, RolloutKernel};
    use crate::model::{Engine, LearnedModel};
    use crate::spec::RolloutPrecision;
    use crate::spec::{Activation, LossMetric, TrainSpec};
    let members = if quick { 4 } else { 20 };
    let seeds: Vec<u64> = (0..members as u64).collect();
    let dataset = random_grub_dataset(30_000, "bench-study", 5);
    let spec = TrainSpec {
        hidden_nodes: 128,
        activation: Activation::Tanh,
        loss: LossMetric::SmoothL1,
        batch_size: 256,
        epochs: if quick { 1 } else { 3 },
        ..Default::default()
    };
    let [kernel, libtorch] = epoch_seconds(&dataset, &spec, &seeds, [Engine::Auto, Engine::Libtorch], 1);

    let plant = Grub::default();
    let mut control = crate::spec::ControlSpec::default();
    (control.nempc.population, control.nempc.parents, control.nempc.strangers, control.nempc.horizon) =
        (200, 100, 40, 20);
    let layout = crate::plant::Robot::of(&plant);
    let states = control.state_indices(&layout).expect("grub angles");
    let reference =
        Reference::new(&control.reference, &layout, &states, std::path::Path::new(".")).expect("default reference");
    let b = plant.bounds();
    let mid = b.u_mid();
    let steps = if quick { 5 } else { 15 };
    let row = |name: String, (median_s, min_s): (f64, f64), runs: usize, note: String| Measurement {
        name,
        median_s,
        min_s,
        runs,
        note,
    };
    let mut nempc_rows = Vec::new();
    for (extra, shape) in [(0, "12 → 128 → 8"), (1, "12 → 128 → 128 → 8")] {
        let model = grub_model(&TrainSpec { extra_hidden_layers: extra, epochs: 1, ..spec.clone() });
        let copies = |n: usize| {
            LearnedModel::new(model.network.select(&vec![0; n]), vec![model.cards[0].clone(); n]).expect("copies build")
        };
        let controller = |n: usize, kernel, seeds: &[u64]| {
            let rollout = LearnedRollout::with(copies(n), kernel, RolloutPrecision::F32);
            Nempc::new(Box::new(rollout), &control, b, &states, seeds).expect("the study's settings are valid")
        };
        let fused = controller(members, RolloutKernel::Auto, &seeds);
        let lib = controller(members, RolloutKernel::Libtorch, &seeds);
        let lones = seeds.iter().map(|&k| controller(1, RolloutKernel::Auto, &[k])).collect();
        let fused_note = format!(" ({})", LearnedRollout::new(copies(1)).path_name());
        let t = time_groups(&mut [vec![fused], vec![lib], lones], steps, &plant.default_state(), &mid, &reference);
        nempc_rows.push(row(
            format!("study: nempc {shape}{fused_note}"),
            t[0],
            steps,
            format!(
                "tanh, {members} in lock-step, P = 200, H = 20; {:.2}× libtorch's speed, {:.2}× the time of \
                 {members} lone trials (medians)",
                t[1].0 / t[0].0,
                t[0].0 / t[2].0
            ),
        ));
        nempc_rows.push(row("  baseline: libtorch".into(), t[1], steps, String::new()));
        nempc_rows.push(row(format!("  baseline: {members} lone"), t[2], steps, "one after another".into()));
    }
    vec![
        kernel.row(
            format!("study: train {members} tanh seeds ({})", train_engine(&spec)),
            format!("12 → 128 → 8, 24k rows, batch 256; {:.2}× libtorch's speed", libtorch.least / kernel.least),
        ),
        libtorch.row(format!("  baseline: libtorch, {members} seeds"), "autograd".into()),
    ]
    .into_iter()
    .chain(nempc_rows)
    .collect()
}
