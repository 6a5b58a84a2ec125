//! `moldy doctor`: the versions and capabilities users paste into bug reports.

use std::fmt::Write as _;

/// Facts about this build and machine.
#[derive(Debug, Clone)]
pub struct DoctorReport {
    pub moldy_version: &'static str,
    pub libtorch_version: &'static str,
    pub libtorch_dir: &'static str,
    /// libtorch_cuda.so is mapped into this process (linked despite as-needed linking).
    pub cuda_linked: bool,
    pub cuda_available: bool,
    pub cuda_devices: i64,
    pub cudnn_available: bool,
    pub torch_threads: i32,
    pub cores: usize,
    pub sqlite_version: &'static str,
    /// The MuJoCo library this process loaded, and where from.
    pub mujoco_version: &'static str,
    pub mujoco_library: String,
    pub cpu_features: Vec<&'static str>,
    /// What the hand-written kernels may use: the CPU's features under `MOLDY_ISA`.
    pub kernel_isa: String,
}

impl DoctorReport {
    pub fn collect() -> Self {
        let maps = std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
        Self {
            moldy_version: env!("CARGO_PKG_VERSION"),
            libtorch_version: option_env!("MOLDY_LIBTORCH_VERSION").unwrap_or("unknown"),
            libtorch_dir: option_env!("MOLDY_LIBTORCH_LIB").unwrap_or("unknown"),
            cuda_linked: maps.contains("libtorch_cuda.so"),
            cuda_available: tch::Cuda::is_available(),
            cuda_devices: tch::Cuda::device_count(),
            cudnn_available: tch::Cuda::cudnn_is_available(),
            torch_threads: tch::get_num_threads(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            sqlite_version: rusqlite::version(),
            mujoco_version: mujoco_rs::mujoco_version(),
            mujoco_library: maps
                .lines()
                .filter_map(|l| l.split_whitespace().nth(5))
                .find(|p| p.contains("libmujoco"))
                .unwrap_or("unknown")
                .to_string(),
            cpu_features: crate::util::machine::cpu_features(),
            kernel_isa: moldy_kernels::summary(),
        }
    }

    pub fn render(&self) -> String {
        let yes = |b: bool| if b { "yes" } else { "no" };
        let mut s = String::new();
        let _ = writeln!(s, "moldy          {}", self.moldy_version);
        let _ = writeln!(s, "libtorch       {} ({})", self.libtorch_version, self.libtorch_dir);
        let _ = writeln!(s, "cuda linked    {}", yes(self.cuda_linked));
        let _ = writeln!(s, "cuda available {}", yes(self.cuda_available));
        let _ = writeln!(s, "cuda devices   {}", self.cuda_devices);
        let _ = writeln!(s, "cudnn          {}", yes(self.cudnn_available));
        let _ = writeln!(s, "threads        libtorch intra-op {}, cores {}", self.torch_threads, self.cores);
        let _ = writeln!(s, "sqlite         {}", self.sqlite_version);
        let fit = match crate::plant::mujoco_version_problem(self.mujoco_version) {
            None => String::new(),
            Some(problem) => format!("; {problem}"),
        };
        let _ = writeln!(s, "mujoco         {} ({}){fit}", self.mujoco_version, self.mujoco_library);
        let _ = writeln!(
            s,
            "cpu features   {}",
            if self.cpu_features.is_empty() { "-".into() } else { self.cpu_features.join(" ") }
        );
        let _ = writeln!(s, "kernels use    {}", self.kernel_isa);
        let _ = writeln!(s, "cpu            {}", crate::util::machine::cpu_description());
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_reflects_the_linked_libtorch() {
        let r = DoctorReport::collect();
        // The build script read the version from the libtorch we linked; tch pins 2.11.0.
        assert!(r.libtorch_version.starts_with("2.11.0"), "{}", r.libtorch_version);
        assert!(r.torch_threads >= 1);
        assert_eq!(r.cuda_available, r.cuda_devices > 0);
        let text = r.render();
        assert!(text.contains("libtorch       2.11.0"));
        assert!(text.contains(&format!("sqlite         {}", rusqlite::version())));
        // The MuJoCo that mujoco-rs's bindings were made for, loaded from the wheel `make setup` installs.
        assert!(
            text.contains("mujoco         3.17.0 (") && r.mujoco_library.ends_with("libmujoco.so.3.17.0"),
            "{text}"
        );
    }
}
