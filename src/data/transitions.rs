//! `Transitions`: (x, u) → x⁺ samples in f64 as produced by a generator or an import, and their conversion into a
//! split, normalized-ready `Dataset`.

use super::dataset::{Dataset, DatasetMeta, Split, Table};
use crate::spec::Target;
use crate::util::rng::Rng;

/// Row-major samples: `x` and `x_next` are rows × nx, `u` rows × nu.
#[derive(Debug, Clone, PartialEq)]
pub struct Transitions {
    pub nx: usize,
    pub nu: usize,
    pub x: Vec<f64>,
    pub u: Vec<f64>,
    pub x_next: Vec<f64>,
    /// True when consecutive rows are neighbours in time (a trajectory).
    pub sequential: bool,
}

/// Blocks a sequential dataset is cut into for the split; whole blocks go to validation.
const SPLIT_BLOCKS: usize = 10;

impl Transitions {
    pub fn rows(&self) -> usize {
        self.x.len() / self.nx.max(1)
    }

    /// Network inputs [x, u] and targets (Δx or x⁺), rounded to f32 only after the difference is taken in f64.
    pub fn tables(&self, target: Target) -> (Table, Table) {
        let rows = self.rows();
        let (nx, nu) = (self.nx, self.nu);
        let mut inputs = Vec::with_capacity(rows * (nx + nu));
        let mut targets = Vec::with_capacity(rows * nx);
        for r in 0..rows {
            let x = &self.x[r * nx..(r + 1) * nx];
            inputs.extend(x.iter().map(|&v| v as f32));
            inputs.extend(self.u[r * nu..(r + 1) * nu].iter().map(|&v| v as f32));
            let xn = &self.x_next[r * nx..(r + 1) * nx];
            match target {
                Target::DeltaX => targets.extend(xn.iter().zip(x).map(|(a, b)| (a - b) as f32)),
                Target::NextX => targets.extend(xn.iter().map(|&v| v as f32)),
            }
        }
        (Table { rows, cols: nx + nu, data: inputs }, Table { rows, cols: nx, data: targets })
    }

    /// Splits into training and validation and fits the normalization on the training rows.
    pub fn into_dataset(self, meta: DatasetMeta, validation_fraction: f64, rng: &mut Rng) -> Dataset {
        let (train_ix, val_ix) = split_indices(self.rows(), validation_fraction, self.sequential, rng);
        self.into_split_dataset(meta, &train_ix, &val_ix)
    }

    /// The dataset of the rows `train_ix` and `val_ix`, the normalization fitted on the training rows.
    pub fn into_split_dataset(self, mut meta: DatasetMeta, train_ix: &[usize], val_ix: &[usize]) -> Dataset {
        let (inputs, targets) = self.tables(meta.target);
        meta.sequential = self.sequential;
        meta.train_rows = train_ix.len();
        meta.validation_rows = val_ix.len();
        let train = Split { inputs: inputs.select(train_ix), targets: targets.select(train_ix) };
        let validation = Split { inputs: inputs.select(val_ix), targets: targets.select(val_ix) };
        Dataset::new(meta, train, validation)
    }
}

/// Training and validation row indices. Independent samples are shuffled; a trajectory is cut into contiguous
/// blocks and whole blocks are held out, so validation rows are not the neighbours of training rows.
pub fn split_indices(
    rows: usize,
    validation_fraction: f64,
    sequential: bool,
    rng: &mut Rng,
) -> (Vec<usize>, Vec<usize>) {
    let n_val = ((rows as f64 * validation_fraction).round() as usize).clamp(1, rows.saturating_sub(1).max(1));
    if !sequential {
        let mut all: Vec<usize> = (0..rows).collect();
        rng.shuffle(&mut all);
        let val = all[..n_val].to_vec();
        let mut train = all[n_val..].to_vec();
        train.sort_unstable();
        let mut val = val;
        val.sort_unstable();
        return (train, val);
    }
    let blocks = SPLIT_BLOCKS.min(rows);
    let n_val_blocks =
        ((blocks as f64 * validation_fraction).round() as usize).clamp(1, blocks.saturating_sub(1).max(1));
    let mut order: Vec<usize> = (0..blocks).collect();
    rng.shuffle(&mut order);
    let held: Vec<usize> = order[..n_val_blocks].to_vec();
    let block_of = |r: usize| r * blocks / rows;
    let (val, train): (Vec<usize>, Vec<usize>) = (0..rows).partition(|&r| held.contains(&block_of(r)));
    (train, val)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_split_is_a_partition_of_the_right_size() {
        let mut rng = Rng::new(1);
        let (train, val) = split_indices(1000, 0.2, false, &mut rng);
        assert_eq!(val.len(), 200);
        assert_eq!(train.len(), 800);
        let mut all: Vec<usize> = train.iter().chain(&val).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..1000).collect::<Vec<_>>());
        // Shuffled: validation rows are spread over the whole range, not one block.
        assert!(val.iter().any(|&r| r < 300) && val.iter().any(|&r| r > 700));
    }

    #[test]
    fn sequential_split_holds_out_contiguous_blocks() {
        let mut rng = Rng::new(2);
        let (train, val) = split_indices(1000, 0.2, true, &mut rng);
        assert_eq!(val.len(), 200);
        assert_eq!(train.len(), 800);
        // Two blocks of 100 consecutive rows: few boundaries between validation and training.
        let boundaries = val.windows(2).filter(|w| w[1] != w[0] + 1).count();
        assert!(boundaries <= 1, "validation is not in contiguous blocks: {boundaries} gaps");
    }

    #[test]
    fn targets_are_differences_or_next_states() {
        let t =
            Transitions { nx: 2, nu: 1, x: vec![1.0, 2.0], u: vec![0.5], x_next: vec![1.5, 1.0], sequential: false };
        let (inp, d) = t.tables(Target::DeltaX);
        assert_eq!(inp.data, vec![1.0, 2.0, 0.5]);
        assert_eq!(d.data, vec![0.5, -1.0]);
        let (_, n) = t.tables(Target::NextX);
        assert_eq!(n.data, vec![1.5, 1.0]);
    }
}
