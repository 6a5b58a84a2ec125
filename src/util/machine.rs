//! This machine as a run's provenance and `moldy doctor` describe it: the CPU's model name and the SIMD features
//! that set its speed.

/// This CPU as a run's provenance records it: its model name (from /proc/cpuinfo) and the SIMD features that set
/// its speed, e.g. `Intel(R) Xeon(R) Processor (avx2 fma avx512f)`; results differ between CPUs because the kernels
/// round differently.
pub fn cpu_description() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = info
        .lines()
        .find(|l| l.starts_with("model name") || l.starts_with("Model"))
        .and_then(|l| l.split_once(':'))
        .map_or_else(|| std::env::consts::ARCH.to_string(), |(_, v)| v.trim().to_string());
    let features = cpu_features();
    if features.is_empty() {
        model
    } else {
        format!("{model} ({})", features.join(" "))
    }
}

/// The SIMD features that decide how fast fp32/bf16 model evaluation can be on this CPU (from /proc/cpuinfo, which
/// also names AMX, whose detection macro is not stable in Rust yet).
pub fn cpu_features() -> Vec<&'static str> {
    const INTERESTING: [&str; 6] = ["avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"];
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags: std::collections::HashSet<&str> = info
        .lines()
        .find(|l| l.starts_with("flags"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, f)| f.split_whitespace().collect())
        .unwrap_or_default();
    INTERESTING.into_iter().filter(|f| flags.contains(f)).collect()
}
