//! The one seeded random number generator every stage draws from, so that the same spec and seed give the same
//! numbers on every machine and every version of our dependencies.

/// Every named stream, in one place. A stream id is unique only among the forks of one parent, and changing one
/// changes every number drawn from it, so each constant says which parent it is forked from and what draws on it.
pub mod streams {
    // Forked from the experiment seed, `Rng::new(spec.seed)`.
    /// The simulated dataset's states and commands.
    pub const DATASET: u64 = 1;
    /// The held commands of open-loop validation.
    pub const VALIDATE: u64 = 3;
    /// The control seed: closed-loop trial k's measurement noise is its stream k.
    pub const CONTROL: u64 = 4;
    /// NEMPC's genetic algorithm: model k's NEMPC seed is the first draw of this stream's stream k, the analytical
    /// baseline's that of [`ANALYTICAL`]. Apart from [`CONTROL`], whose stream k is trial k's noise.
    pub const NEMPC: u64 = 5;
    /// MPPI's noise, as [`NEMPC`] for NEMPC: model k's seed is the first draw of its stream k.
    pub const MPPI: u64 = 6;
    /// CEM's draws, as [`NEMPC`] for NEMPC.
    pub const CEM: u64 = 7;
    /// The held commands of tuning's open-loop objective: not [`VALIDATE`]'s, so that models are not validated on
    /// the rollout their hyperparameters were chosen on.
    pub const TUNE_OPEN_LOOP: u64 = 21;
    /// The data-collection schedule `moldy schedule` writes: its values and hold times.
    pub const SCHEDULE: u64 = 22;
    /// The emulator: its parameter mismatch, then (stream 1) its sensor noise and dropped messages.
    pub const EMULATOR: u64 = 23;
    /// Ensemble member k's seed is the first draw of stream `MEMBERS + k` (at most [`MAX_MEMBERS`] members).
    pub const MEMBERS: u64 = 1000;
    /// Tuning trial n's model is member `TUNING_MEMBERS + n`, past every ensemble member.
    pub const TUNING_MEMBERS: u64 = 10_000;
    /// The most members one ensemble may have, so that its streams stay below the tuning trials'.
    pub const MAX_MEMBERS: u64 = TUNING_MEMBERS - 1;

    // Forked from a member's seed.
    /// Initial weights.
    pub const INIT: u64 = 11;
    /// The order of each epoch's batches.
    pub const SHUFFLE: u64 = 12;
    /// Dropout masks, forked again by training step and layer.
    pub const DROPOUT: u64 = 13;

    // Forked from [`NEMPC`], [`MPPI`] and [`CEM`].
    /// The analytical-model baseline's seed of that planner (past any model index).
    pub const ANALYTICAL: u64 = u64::MAX;

    // Forked from `Rng::new(0)`, so that the same results database always gives the same intervals.
    /// The bootstrap resampling of `moldy query iae`, `moldy query compare` and the IAE figure.
    pub const BOOTSTRAP: u64 = 31;

    // Forked from a sampler's seed: trial n's suggestions draw on stream n.
    /// The grid sampler's order of the grid's points (past any trial number).
    pub const GRID_ORDER: u64 = u64::MAX;
}

/// xoshiro256** seeded through splitmix64: small, fast, and fully specified here, so results never change with an
/// external crate's algorithm choice.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let s = [splitmix64(&mut sm), splitmix64(&mut sm), splitmix64(&mut sm), splitmix64(&mut sm)];
        Self { s }
    }

    /// An independent stream for a named sub-task (a seed, a trial, a worker), derived without consuming `self`.
    pub fn fork(&self, stream: u64) -> Self {
        let mut sm = self.s[0] ^ self.s[2].rotate_left(17) ^ stream.wrapping_mul(0xD6E8_FEB8_6659_FD93);
        Self::new(splitmix64(&mut sm))
    }

    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n); `n` must be positive. Lemire's multiply-shift, unbiased by rejection.
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below needs a positive bound");
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }

    /// Standard normal by the Box–Muller transform (one draw per call keeps the stream simple to reason about).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1], so ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Standard normals into `out` by Marsaglia's polar method: a point drawn uniformly in the unit disc gives two
    /// independent normals with one logarithm and one square root, and no sine or cosine (`normal`'s Box–Muller
    /// needs both), for the planners' bulk noise. A stream of its own: it is not `normal` called `out.len()` times.
    pub fn fill_normal(&mut self, out: &mut [f64]) {
        let mut pairs = out.chunks_exact_mut(2);
        for pair in &mut pairs {
            let (u, v, s) = loop {
                let u = 2.0 * self.uniform() - 1.0;
                let v = 2.0 * self.uniform() - 1.0;
                let s = u * u + v * v;
                // About 21 % of the square's points fall outside the disc; the centre would divide by zero.
                if s < 1.0 && s > 0.0 {
                    break (u, v, s);
                }
            };
            let factor = (-2.0 * s.ln() / s).sqrt();
            pair[0] = u * factor;
            pair[1] = v * factor;
        }
        if let [last] = pairs.into_remainder() {
            *last = self.normal();
        }
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_of_one_parent_never_share_an_id() {
        use streams::*;
        let roots = [DATASET, VALIDATE, CONTROL, NEMPC, TUNE_OPEN_LOOP];
        for (i, a) in roots.iter().enumerate() {
            assert!(roots[i + 1..].iter().all(|b| a != b), "stream {a} twice among the experiment seed's");
            // The member and tuning ranges start past every fixed stream.
            assert!(*a < MEMBERS);
        }
        let member = [INIT, SHUFFLE, DROPOUT];
        assert!(member.iter().enumerate().all(|(i, a)| member[i + 1..].iter().all(|b| a != b)));
    }

    #[test]
    fn same_seed_same_stream_and_forks_differ() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let xs: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..5).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut f1 = Rng::new(7).fork(1);
        let mut f2 = Rng::new(7).fork(2);
        assert_ne!(f1.next_u64(), f2.next_u64());
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::new(42);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = r.uniform();
            assert!((0.0..1.0).contains(&x));
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.002, "var {var}");
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = r.normal();
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "normal mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "normal var {var}");
    }

    #[test]
    fn bulk_normals_have_unit_moments_and_the_pairs_halves_are_uncorrelated() {
        let mut r = Rng::new(5);
        let mut xs = vec![0.0; 200_001]; // odd: the last value comes from `normal`
        r.fill_normal(&mut xs);
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        // The 4th moment of a normal is 3: the polar method's values are exactly normal, not merely unit-variance.
        let kurtosis = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n / (var * var);
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.02, "mean {mean}, var {var}");
        assert!((kurtosis - 3.0).abs() < 0.1, "kurtosis {kurtosis}");
        // The two values of one pair are independent: their correlation is within sampling error (1/√n ≈ 0.003).
        let pairs = xs.chunks_exact(2);
        let corr = pairs.map(|p| p[0] * p[1]).sum::<f64>() / (n / 2.0);
        assert!(corr.abs() < 0.015, "correlation {corr}");
        assert!(xs[200_000].is_finite());
        let mut again = vec![0.0; 200_001];
        Rng::new(5).fill_normal(&mut again);
        assert_eq!(xs, again);
    }

    #[test]
    fn below_is_uniform_and_shuffle_is_a_permutation() {
        let mut r = Rng::new(3);
        let mut counts = [0usize; 6];
        for _ in 0..60_000 {
            counts[r.below(6) as usize] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
        let mut v: Vec<usize> = (0..100).collect();
        r.shuffle(&mut v);
        assert_ne!(v, (0..100).collect::<Vec<_>>());
        v.sort_unstable();
        assert_eq!(v, (0..100).collect::<Vec<_>>());
    }
}
