//! Keeps freed memory in the process for reuse. libtorch allocates and frees every op's output; with glibc's
//! defaults, blocks above 128 KiB are mapped and unmapped each time and freed heap tops are trimmed, so the next
//! op page-faults the same memory back in, 4 KiB at a time, millions of times over a study.

/// Serves blocks below 32 MiB from malloc's heaps and never trims them, unless the user set glibc's malloc
/// tunables themselves. Peak memory is what the process used anyway; it is only not handed back between stages.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let user_set = std::env::vars_os().any(|(k, _)| {
            let k = k.to_string_lossy();
            k == "GLIBC_TUNABLES" || k.starts_with("MALLOC_")
        });
        if user_set {
            return;
        }
        moldy_kernels::sys::malloc_thresholds(32 << 20, i32::MAX);
    }
}

#[cfg(test)]
mod tests {
    /// Minor page faults of the calling thread so far (`/proc/thread-self/stat`, field 10).
    fn thread_faults() -> Option<u64> {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
        // Fields after the parenthesised command name, which may hold spaces.
        let rest = &stat[stat.rfind(')')? + 2..];
        rest.split(' ').nth(7)?.parse().ok()
    }

    #[test]
    fn freed_blocks_on_a_worker_thread_are_reused_without_page_faults() {
        if !cfg!(all(target_os = "linux", target_env = "gnu")) || thread_faults().is_none() {
            eprintln!("skipped: not glibc on Linux");
            return;
        }
        super::keep_freed_memory();
        // A worker thread (its own malloc arena, as a study's jobs have) allocating, filling and freeing three
        // 2 MiB blocks per round, as a libtorch op sequence does with its outputs.
        let faults = std::thread::spawn(|| {
            let round = || {
                let blocks: Vec<Vec<u8>> = (0..3).map(|k| vec![k as u8 + 1; 2 << 20]).collect();
                std::hint::black_box(&blocks);
            };
            for _ in 0..5 {
                round();
            }
            let before = thread_faults().expect("read above");
            for _ in 0..100 {
                round();
            }
            thread_faults().expect("read above") - before
        })
        .join()
        .expect("the worker runs");
        // 1536 faults a round if the blocks' memory went back to the kernel each time (glibc's default).
        assert!(faults < 1536 * 100 / 100, "{faults} page faults for 100 rounds");
    }
}
