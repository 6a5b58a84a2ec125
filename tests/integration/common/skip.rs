//! The loud skip of a check whose subject (Slurm, ROS, Python's rosbags) is not installed here.

/// A check that cannot run here: a failure under CI, a loud skip elsewhere (stderr and `$MOLDY_SKIP_LOG`).
pub fn skipped(test: &str, reason: &str) {
    if std::env::var_os("CI").is_some() {
        panic!("{test}: {reason}; CI is set, so it must run");
    }
    moldy::kernels::isa::testing::skipped(test, reason);
}
