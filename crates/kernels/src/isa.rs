//! Which optional instruction sets this process may use, as proof tokens.
//!
//! A token such as [`Avx512Fp16`] has no public constructor: [`Avx512Fp16::detect`] is the only way to get one,
//! and it returns `None` unless the CPU has the feature *and* the cap allows it; the SIMD paths of
//! [`crate::path`] work the same way. So code that has not asked the CPU cannot reach the instructions: the SIGILL
//! of a test that forced a kernel on an AVX2 machine is a type error.
//!
//! The cap is [`ENV`] (`MOLDY_ISA`): `portable`, `avx2`, `avx512` or `native` (the default, everything the CPU
//! has). It lets a bigger CPU run the paths of a smaller one, which is how `make test` runs the kernel-selecting
//! tests as an AVX2 machine would. `avx2` is the level of the 128- and 256-bit vector units, so on aarch64 it
//! allows NEON. `avx512` allows AVX-512 but not AVX512-FP16, so an FP16 machine can test the f32 kernels too.

use std::fmt;
use std::io::Write;
use std::sync::OnceLock;

/// The environment variable that caps the instruction sets in use.
pub const ENV: &str = "MOLDY_ISA";

/// A cap on the optional instruction sets, lowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// No optional instruction set: the libtorch and plain Rust paths only.
    Portable,
    /// Up to AVX2 and FMA (x86-64-v3), or NEON on aarch64.
    Avx2,
    /// Up to AVX-512 F, BW, CD, DQ and VL (x86-64-v4), without AVX512-FP16.
    Avx512,
    /// Everything the CPU has.
    Native,
}

impl Level {
    const ALL: [Level; 4] = [Level::Portable, Level::Avx2, Level::Avx512, Level::Native];

    /// The name `MOLDY_ISA` takes for this level.
    pub fn name(self) -> &'static str {
        match self {
            Level::Portable => "portable",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
            Level::Native => "native",
        }
    }

    /// Reads a level as `MOLDY_ISA` spells it (case and surrounding blanks ignored).
    pub fn parse(value: &str) -> Result<Level, UnknownLevel> {
        let v = value.trim().to_ascii_lowercase();
        Level::ALL.into_iter().find(|l| l.name() == v).ok_or_else(|| UnknownLevel { value: value.to_string() })
    }
}

/// A `MOLDY_ISA` value that names no level.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownLevel {
    pub value: String,
}

impl fmt::Display for UnknownLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = Level::ALL.iter().map(|l| l.name()).collect();
        write!(f, "{ENV}={:?} names no instruction-set level (expected one of {})", self.value, names.join(", "))
    }
}

impl std::error::Error for UnknownLevel {}

/// The cap `MOLDY_ISA` sets: `Native` when it is unset or empty.
pub fn cap_from_env() -> Result<Level, UnknownLevel> {
    match std::env::var(ENV) {
        Ok(v) if !v.trim().is_empty() => Level::parse(&v),
        _ => Ok(Level::Native),
    }
}

/// The cap in force for this process, read once. An unknown value counts as `Portable`, the one reading that can
/// never reach a missing instruction; the binary refuses it at start (`cap_from_env`) before anything runs.
pub fn cap() -> Level {
    static CAP: OnceLock<Level> = OnceLock::new();
    *CAP.get_or_init(|| cap_from_env().unwrap_or(Level::Portable))
}

/// The optional features this CPU has, as far as moldy's kernels care.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cpu {
    /// x86-64-v3: AVX2, FMA and their companions.
    pub avx2_fma: bool,
    /// x86-64-v4: AVX-512 F, BW, CD, DQ and VL.
    pub avx512f: bool,
    /// AVX512-FP16 with the F, BW, DQ and VL subsets its kernels use, and F16C for packing.
    pub avx512fp16: bool,
    /// aarch64 NEON (Advanced SIMD).
    pub neon: bool,
}

impl Cpu {
    /// This CPU's features (the runtime check; cached by the standard library).
    pub fn detect() -> Cpu {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            let v4 = pulp::x86::V4::is_available();
            Cpu {
                avx2_fma: pulp::x86::V3::is_available(),
                avx512f: v4,
                avx512fp16: v4 && has!("avx512fp16") && has!("f16c"),
                neon: false,
            }
        }
        #[cfg(target_arch = "aarch64")]
        {
            Cpu { neon: pulp::aarch64::Neon::is_available(), ..Cpu::default() }
        }
        #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
        {
            Cpu::default()
        }
    }

    /// The features left of `self` under `cap`.
    pub fn capped(self, cap: Level) -> Cpu {
        Cpu {
            avx2_fma: self.avx2_fma && cap >= Level::Avx2,
            avx512f: self.avx512f && cap >= Level::Avx512,
            avx512fp16: self.avx512fp16 && cap >= Level::Native,
            neon: self.neon && cap >= Level::Avx2,
        }
    }

    fn names(self) -> Vec<&'static str> {
        let mut names = Vec::new();
        for (on, name) in [
            (self.avx2_fma, "avx2+fma"),
            (self.avx512f, "avx512"),
            (self.avx512fp16, "avx512fp16"),
            (self.neon, "neon"),
        ] {
            if on {
                names.push(name);
            }
        }
        names
    }
}

/// The features this process may use: the CPU's, under the cap.
pub fn usable() -> Cpu {
    Cpu::detect().capped(cap())
}

/// One line on what the kernels may use and why, for `moldy doctor` and the bench tables.
pub fn summary() -> String {
    let (cpu, cap) = (Cpu::detect(), cap());
    let list = |names: Vec<&str>| if names.is_empty() { "none".to_string() } else { names.join(" ") };
    let used = list(cpu.capped(cap).names());
    if cap == Level::Native {
        format!("{used} (all this CPU has)")
    } else {
        format!("{used} (CPU has: {}; capped by {ENV}={})", list(cpu.names()), cap.name())
    }
}

/// Proof that this process may run AVX512-FP16 (with AVX-512 F, BW, DQ, VL and F16C): only
/// [`Avx512Fp16::detect`] makes one.
#[derive(Clone, Copy, Debug)]
pub struct Avx512Fp16 {
    _proof: (),
}

impl Avx512Fp16 {
    /// A token when the CPU has AVX512-FP16 and its companions, and the cap is `native`.
    pub fn detect() -> Option<Avx512Fp16> {
        usable().avx512fp16.then_some(Avx512Fp16 { _proof: () })
    }
}

/// Tests that need an instruction set report loudly when they cannot run.
pub mod testing {
    use super::*;

    /// The environment variable naming a file that every skipped test appends a line to; `make test` prints it.
    pub const SKIP_LOG: &str = "MOLDY_SKIP_LOG";

    /// Records that `test` could not run its subject: a line on stderr and in the `MOLDY_SKIP_LOG` file.
    pub fn skipped(test: &str, reason: &str) {
        let line = format!("SKIPPED {test}: {reason}");
        eprintln!("{line}");
        if let Some(path) = std::env::var_os(SKIP_LOG) {
            let file = std::fs::OpenOptions::new().create(true).append(true).open(&path);
            // One write per line: appends from parallel tests do not interleave.
            if let Err(e) = file.and_then(|mut f| f.write_all(format!("{line}\n").as_bytes())) {
                panic!("cannot append to {SKIP_LOG}={}: {e}", path.to_string_lossy());
            }
        }
    }

    fn why_not(has: bool, feature: &str) -> String {
        if has {
            format!("this CPU has {feature}, but {ENV}={} leaves it out", cap().name())
        } else {
            format!("this CPU lacks {feature}")
        }
    }

    /// The AVX512-FP16 token, or a loud skip of `test` saying why there is none.
    pub fn avx512_fp16_or_skip(test: &str) -> Option<Avx512Fp16> {
        let token = Avx512Fp16::detect();
        if token.is_none() {
            skipped(test, &why_not(Cpu::detect().avx512fp16, "avx512fp16"));
        }
        token
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_parse_by_name_and_unknown_ones_are_named_in_the_error() {
        for level in Level::ALL {
            assert_eq!(Level::parse(level.name()), Ok(level));
        }
        assert_eq!(Level::parse(" AVX2 "), Ok(Level::Avx2));
        let err = Level::parse("avx3").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("MOLDY_ISA=\"avx3\"") && text.contains("portable, avx2, avx512, native"), "{text}");
    }

    #[test]
    fn a_cap_removes_exactly_the_features_above_it() {
        let all = Cpu { avx2_fma: true, avx512f: true, avx512fp16: true, neon: false };
        assert_eq!(all.capped(Level::Native), all);
        assert_eq!(all.capped(Level::Avx512), Cpu { avx512fp16: false, ..all });
        assert_eq!(all.capped(Level::Avx2), Cpu { avx2_fma: true, ..Cpu::default() });
        assert_eq!(all.capped(Level::Portable), Cpu::default());
        // A cap never adds what the CPU lacks.
        let avx2 = Cpu { avx2_fma: true, ..Cpu::default() };
        assert_eq!(avx2.capped(Level::Native), avx2);
    }

    #[test]
    fn tokens_exist_only_where_the_cpu_and_the_cap_allow() {
        let allowed = usable();
        assert_eq!(Avx512Fp16::detect().is_some(), allowed.avx512fp16);
        // What the cap allows is a subset of what the CPU has.
        let cpu = Cpu::detect();
        assert!(!allowed.avx512f || cpu.avx512f);
        assert!(!allowed.avx512fp16 || cpu.avx512fp16);
        assert!(summary().contains(if cap() == Level::Native { "all this CPU has" } else { "capped by" }));
    }
}
