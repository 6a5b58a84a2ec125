//! moldy's fuzz tests, on stable Rust. A test binary that links this crate gets:
//! - [`fuzz`]: a proptest runner seeded from the test's name (the same cases every run, so a failure reproduces),
//!   running `MOLDY_FUZZ_CASES` cases (default: what the test asks for, sized so `make test` spends about a minute
//!   on all of them), that fails a case which panics, takes longer than [`CASE_SECONDS`], or holds more memory than
//!   the test allows, and shrinks it to a small input before reporting it;
//! - [`mutations`]: inputs made from a real fixture by the edits that corrupt files in practice (overwritten runs,
//!   flipped bits, length fields set to extremes, inserted and deleted bytes, truncation);
//! - the binary's global allocator, which counts each thread's memory and refuses any one allocation above
//!   [`LARGEST_ALLOCATION`], so a length read from a hostile file cannot take the machine's memory.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use proptest;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};

/// The largest single allocation a fuzzed reader may make (1 GiB): a request above it is refused, and Rust aborts
/// the test binary saying how many bytes were asked for, which fails the test loudly.
pub const LARGEST_ALLOCATION: usize = 1 << 30;

#[global_allocator]
static ALLOCATOR: moldy_kernels::sys::TrackingAllocator =
    moldy_kernels::sys::TrackingAllocator::new(LARGEST_ALLOCATION);

/// How long one case may run before the binary is stopped as hung (a reader is linear in its input; a fixture
/// parses in milliseconds).
pub const CASE_SECONDS: u64 = 10;

/// The number of cases to run: `MOLDY_FUZZ_CASES` when set (a positive integer), else `default`.
pub fn cases(default: u32) -> u32 {
    match std::env::var("MOLDY_FUZZ_CASES") {
        Ok(v) => match v.trim().parse::<u32>() {
            Ok(n) if n > 0 => n,
            _ => panic!("MOLDY_FUZZ_CASES={v:?} is not a positive whole number"),
        },
        Err(_) => default,
    }
}

/// A 32-byte seed from the test's name (FNV-1a, spread over four words), so each fuzz test has its own stream.
fn seed(name: &str) -> [u8; 32] {
    let mut out = [0u8; 32];
    for (k, chunk) in out.chunks_mut(8).enumerate() {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ (k as u64);
        for b in name.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        chunk.copy_from_slice(&h.to_le_bytes());
    }
    out
}

/// Stops the process if a case runs past [`CASE_SECONDS`]: a hang is a failure that cannot return.
struct Watchdog {
    started_ms: Arc<AtomicU64>,
    origin: Instant,
}

impl Watchdog {
    fn start(name: &'static str) -> Self {
        let started_ms = Arc::new(AtomicU64::new(u64::MAX));
        let origin = Instant::now();
        let seen = Arc::clone(&started_ms);
        std::thread::spawn(move || loop {
            std::thread::sleep(Duration::from_millis(200));
            if Arc::strong_count(&seen) == 1 {
                return;
            }
            let start = seen.load(Ordering::Relaxed);
            let now = origin.elapsed().as_millis() as u64;
            if start != u64::MAX && now.saturating_sub(start) > CASE_SECONDS * 1000 {
                eprintln!("fuzz {name}: a case ran longer than {CASE_SECONDS} s: the reader hangs");
                std::process::abort();
            }
        });
        Self { started_ms, origin }
    }

    fn case_starts(&self) {
        self.started_ms.store(self.origin.elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    fn case_ends(&self) {
        self.started_ms.store(u64::MAX, Ordering::Relaxed);
    }
}

/// Runs `check` on `cases(default_cases)` inputs drawn from `strategy`, seeded by `name`. A case fails when it
/// panics, returns an error, or holds more than `max_bytes(input)` bytes of memory at once; the failure is shrunk
/// and reported with its input. Prints the count, the time, and the slowest and largest case.
pub fn fuzz<S>(
    name: &'static str,
    default_cases: u32,
    strategy: S,
    max_bytes: impl Fn(&S::Value) -> usize,
    check: impl Fn(&S::Value) -> Result<(), TestCaseError>,
) where
    S: Strategy,
    S::Value: std::fmt::Debug,
{
    let cases = cases(default_cases);
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 2_000,
        // The runner's own rejection and timeout features are not used: each case is bounded here.
        ..Config::default()
    };
    let rng = TestRng::from_seed(RngAlgorithm::ChaCha, &seed(name));
    let mut runner = TestRunner::new_with_rng(config, rng);
    let watchdog = Watchdog::start(name);
    let started = Instant::now();
    // What ran, not what was asked: a failure ends the run early, and shrinking it runs more inputs.
    let ran = std::cell::Cell::new(0u64);
    let slowest = std::cell::Cell::new(Duration::ZERO);
    let largest = std::cell::Cell::new(0usize);
    let result = runner.run(&strategy, |input| {
        ran.set(ran.get() + 1);
        let limit = max_bytes(&input);
        watchdog.case_starts();
        let t0 = Instant::now();
        let (outcome, peak) = moldy_kernels::sys::peak_bytes_during(|| check(&input));
        let took = t0.elapsed();
        watchdog.case_ends();
        slowest.set(slowest.get().max(took));
        largest.set(largest.get().max(peak));
        outcome?;
        if peak > limit {
            return Err(TestCaseError::fail(format!("held {peak} bytes at once, over the {limit} allowed")));
        }
        Ok(())
    });
    let elapsed = started.elapsed();
    let verdict = if result.is_ok() { "passed" } else { "FAILED" };
    eprintln!(
        "fuzz {name}: {verdict}: {} inputs ({cases} asked) in {:.1} s, slowest {:.1} ms, held at most {} KiB",
        ran.get(),
        elapsed.as_secs_f64(),
        slowest.get().as_secs_f64() * 1e3,
        largest.get() / 1024
    );
    match result {
        Ok(()) => {}
        Err(TestError::Fail(why, input)) => panic!("fuzz {name}: {why}\nsmallest failing input: {input:?}"),
        Err(TestError::Abort(why)) => panic!("fuzz {name}: aborted: {why}"),
    }
}

/// A position in a file as a fraction of its length (`u32::MAX` + 1 is the whole file), so an edit lands anywhere in
/// any fixture.
#[derive(Debug, Clone, Copy)]
pub struct At(pub u32);

impl At {
    /// The byte this position names in a file of `len` bytes (`len` > 0).
    pub fn index(self, len: usize) -> usize {
        ((u64::from(self.0) * len as u64) >> 32) as usize
    }
}

/// One edit of a fixture's bytes.
#[derive(Debug, Clone)]
pub enum Edit {
    /// Overwrites a run of bytes (a few KB overwritten mid-file).
    Overwrite(At, Vec<u8>),
    /// Flips one bit.
    Flip(At, u8),
    /// Writes an extreme little-endian 32-bit value (a length or count field).
    Word(At, u32),
    /// Writes an extreme little-endian 64-bit value.
    Long(At, u64),
    /// Inserts bytes.
    Insert(At, Vec<u8>),
    /// Deletes up to this many bytes.
    Delete(At, usize),
    /// Cuts the file here (a recording cut by a power loss).
    Truncate(At),
}

fn extreme_u32() -> impl Strategy<Value = u32> {
    prop_oneof![Just(0u32), Just(1), Just(0x7fff_ffff), Just(0xffff_ffff), Just(0x8000_0000), 0u32..4096, any::<u32>(),]
}

fn extreme_u64() -> impl Strategy<Value = u64> {
    prop_oneof![Just(0u64), Just(u64::MAX), Just(i64::MAX as u64), Just(1 << 40), 0u64..65536, any::<u64>()]
}

fn edit() -> impl Strategy<Value = Edit> {
    let index = || any::<u32>().prop_map(At);
    prop_oneof![
        3 => (index(), prop::collection::vec(any::<u8>(), 1..64)).prop_map(|(i, b)| Edit::Overwrite(i, b)),
        3 => (index(), 0u8..8).prop_map(|(i, b)| Edit::Flip(i, b)),
        3 => (index(), extreme_u32()).prop_map(|(i, v)| Edit::Word(i, v)),
        2 => (index(), extreme_u64()).prop_map(|(i, v)| Edit::Long(i, v)),
        1 => (index(), prop::collection::vec(any::<u8>(), 1..32)).prop_map(|(i, b)| Edit::Insert(i, b)),
        1 => (index(), 1usize..256).prop_map(|(i, n)| Edit::Delete(i, n)),
        1 => index().prop_map(Edit::Truncate),
    ]
}

fn put(bytes: &mut [u8], at: usize, value: &[u8]) {
    let end = (at + value.len()).min(bytes.len());
    let n = end.saturating_sub(at);
    bytes[at..end].copy_from_slice(&value[..n]);
}

/// Applies `edits` to `fixture`, in order.
pub fn apply(fixture: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut bytes = fixture.to_vec();
    for e in edits {
        if bytes.is_empty() {
            break;
        }
        let len = bytes.len();
        match e {
            Edit::Overwrite(i, run) => put(&mut bytes, i.index(len), run),
            Edit::Flip(i, bit) => bytes[i.index(len)] ^= 1 << bit,
            Edit::Word(i, v) => put(&mut bytes, i.index(len), &v.to_le_bytes()),
            Edit::Long(i, v) => put(&mut bytes, i.index(len), &v.to_le_bytes()),
            Edit::Insert(i, run) => {
                let at = i.index(len + 1);
                bytes.splice(at..at, run.iter().copied());
            }
            Edit::Delete(i, n) => {
                let at = i.index(len);
                bytes.drain(at..(at + n).min(len));
            }
            Edit::Truncate(i) => bytes.truncate(i.index(len)),
        }
    }
    bytes
}

/// Inputs made from one of `fixtures` by one to eight edits.
pub fn mutations(fixtures: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    assert!(!fixtures.is_empty(), "mutations need at least one fixture");
    (prop::sample::select(fixtures), prop::collection::vec(edit(), 1..8))
        .prop_map(|(fixture, edits)| apply(&fixture, &edits))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::strategy::ValueTree;

    #[test]
    fn edits_change_the_fixture_the_way_they_say() {
        let f: Vec<u8> = (0..100).collect();
        let at = At;
        assert_eq!(At(u32::MAX).index(100), 99);
        assert_eq!(At(1 << 31).index(100), 50);
        assert_eq!(apply(&f, &[Edit::Truncate(at(0))]), Vec::<u8>::new());
        assert_eq!(apply(&f, &[Edit::Word(at(0), 0xffff_ffff)])[..5], [255, 255, 255, 255, 4]);
        assert_eq!(apply(&f, &[Edit::Delete(at(0), 3)])[..2], [3, 4]);
        assert_eq!(apply(&f, &[Edit::Insert(at(0), vec![9, 9])]).len(), 102);
        assert_eq!(apply(&f, &[Edit::Flip(at(0), 0)])[0], 1);
    }

    #[test]
    fn the_allocator_counts_what_a_thread_holds() {
        let (v, peak) = moldy_kernels::sys::peak_bytes_during(|| vec![0u8; 1 << 20]);
        assert!(peak >= 1 << 20, "peak {peak}");
        drop(v);
        let (_, peak) = moldy_kernels::sys::peak_bytes_during(|| 1 + 1);
        assert!(peak < 1024, "peak {peak}");
    }

    #[test]
    fn a_failing_case_is_found_and_shrunk() {
        let outcome = std::panic::catch_unwind(|| {
            fuzz(
                "selftest",
                500,
                any::<u32>(),
                |_| usize::MAX,
                |&v| {
                    prop_assert!(v < 1_000_000, "too big");
                    Ok(())
                },
            )
        });
        let why = *outcome.expect_err("the property fails for most u32").downcast::<String>().unwrap();
        assert!(why.contains("smallest failing input: 1000000"), "{why}");
    }

    #[test]
    fn the_same_name_draws_the_same_cases() {
        let draw = || {
            let mut r =
                TestRunner::new_with_rng(Config::default(), TestRng::from_seed(RngAlgorithm::ChaCha, &seed("x")));
            (0..5).map(|_| any::<u64>().new_tree(&mut r).unwrap().current()).collect::<Vec<_>>()
        };
        assert_eq!(draw(), draw());
    }
}
