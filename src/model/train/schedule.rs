//! Learning-rate schedules, one state per ensemble member (ReduceLROnPlateau decisions differ per member), with
//! PyTorch's semantics.

use crate::spec::LrSchedule;

/// Per-member learning rates and schedule state.
#[derive(Debug, Clone)]
pub struct Schedule {
    kind: LrSchedule,
    /// Each member's initial (for cyclic: peak) learning rate.
    initial: Vec<f64>,
    epochs: usize,
    pub lr: Vec<f64>,
    best: Vec<f64>,
    bad_epochs: Vec<usize>,
    cooldown: Vec<usize>,
    batches: usize,
}

impl Schedule {
    /// One member per initial learning rate in `learning_rates`.
    pub fn new(kind: &LrSchedule, learning_rates: &[f64], epochs: usize) -> Self {
        let members = learning_rates.len();
        let mut s = Self {
            kind: kind.clone(),
            initial: learning_rates.to_vec(),
            epochs,
            lr: learning_rates.to_vec(),
            best: vec![f64::INFINITY; members],
            bad_epochs: vec![0; members],
            cooldown: vec![0; members],
            batches: 0,
        };
        if let LrSchedule::Cyclic(c) = kind {
            s.lr = vec![c.base_lr; members];
        }
        s
    }

    /// After each batch (only the cyclic schedule moves here).
    pub fn after_batch(&mut self) {
        if let LrSchedule::Cyclic(c) = &self.kind {
            self.batches += 1;
            let it = self.batches as f64;
            let step = c.step_size_up as f64;
            let cycle = (1.0 + it / (2.0 * step)).floor();
            let x = (it / step - 2.0 * cycle + 1.0).abs();
            for (lr, peak) in self.lr.iter_mut().zip(&self.initial) {
                *lr = c.base_lr + (peak - c.base_lr) * (1.0 - x).max(0.0);
            }
        }
    }

    /// After epoch `epoch` (0-based) with each member's validation loss.
    pub fn after_epoch(&mut self, epoch: usize, val_loss: &[f64]) {
        match &self.kind {
            LrSchedule::Constant(_) | LrSchedule::Cyclic(_) => {}
            LrSchedule::Linear(l) => {
                let done = ((epoch + 1) as f64 / self.epochs as f64).min(1.0);
                for (lr, initial) in self.lr.iter_mut().zip(&self.initial) {
                    *lr = initial * (1.0 + (l.end_factor - 1.0) * done);
                }
            }
            LrSchedule::ReduceOnPlateau(p) => {
                for (k, &v) in val_loss.iter().enumerate().take(self.lr.len()) {
                    // mode "min", threshold_mode "rel": better only by a relative margin.
                    if v < self.best[k] * (1.0 - p.threshold) {
                        self.best[k] = v;
                        self.bad_epochs[k] = 0;
                    } else {
                        self.bad_epochs[k] += 1;
                    }
                    if self.cooldown[k] > 0 {
                        self.cooldown[k] -= 1;
                        self.bad_epochs[k] = 0;
                    }
                    if self.bad_epochs[k] > p.patience {
                        let new = (self.lr[k] * p.factor).max(p.min_lr);
                        if self.lr[k] - new > p.eps {
                            self.lr[k] = new;
                        }
                        self.cooldown[k] = p.cooldown;
                        self.bad_epochs[k] = 0;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{CyclicSchedule, LinearSchedule, PlateauSchedule};

    #[test]
    fn plateau_cuts_after_patience_and_independently_per_member() {
        let mut s = Schedule::new(
            &LrSchedule::ReduceOnPlateau(PlateauSchedule { patience: 2, ..Default::default() }),
            &[1.0, 1.0],
            10,
        );
        // Member 0 stalls at 1.0; member 1 keeps improving.
        for (e, v1) in [1.0, 0.9, 0.8, 0.7].iter().enumerate() {
            s.after_epoch(e, &[1.0, *v1]);
        }
        // Epoch 0 sets best; epochs 1, 2, 3 are bad: the third (> patience 2) cuts by 10×.
        assert!((s.lr[0] - 0.1).abs() < 1e-12, "{:?}", s.lr);
        assert_eq!(s.lr[1], 1.0);
        // An improvement smaller than the relative threshold (1e-4) does not count.
        let mut t = Schedule::new(
            &LrSchedule::ReduceOnPlateau(PlateauSchedule { patience: 0, ..Default::default() }),
            &[1.0],
            10,
        );
        t.after_epoch(0, &[1.0]);
        t.after_epoch(1, &[0.99995]);
        assert!((t.lr[0] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn linear_and_cyclic_follow_their_formulas() {
        // Each member scales from its own initial rate.
        let mut l = Schedule::new(&LrSchedule::Linear(LinearSchedule { end_factor: 0.5 }), &[1.0, 0.1], 4);
        l.after_epoch(1, &[0.0, 0.0]);
        assert!((l.lr[0] - 0.75).abs() < 1e-12 && (l.lr[1] - 0.075).abs() < 1e-12);
        l.after_epoch(3, &[0.0, 0.0]);
        assert!((l.lr[0] - 0.5).abs() < 1e-12);
        let mut c =
            Schedule::new(&LrSchedule::Cyclic(CyclicSchedule { base_lr: 0.0, step_size_up: 4 }), &[1.0, 2.0], 4);
        let mut seen = Vec::new();
        for _ in 0..8 {
            c.after_batch();
            seen.push(c.lr[0]);
        }
        assert_eq!(seen, vec![0.25, 0.5, 0.75, 1.0, 0.75, 0.5, 0.25, 0.0]);
        assert_eq!(c.lr[1], 0.0);
    }
}
