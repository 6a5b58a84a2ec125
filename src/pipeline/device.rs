//! Turns the user's device choice (`auto`, `cpu`, `cuda[:N]`) into a libtorch device, checking that it exists.

use crate::spec::DeviceChoice;

/// The libtorch device for `choice`; `auto` picks CUDA 0 when libtorch sees a GPU.
pub fn resolve(choice: DeviceChoice) -> Result<tch::Device, crate::Error> {
    match choice {
        DeviceChoice::Cpu => Ok(tch::Device::Cpu),
        DeviceChoice::Auto => Ok(if tch::Cuda::is_available() { tch::Device::Cuda(0) } else { tch::Device::Cpu }),
        DeviceChoice::Cuda(n) => {
            let count = tch::Cuda::device_count().max(0) as usize;
            if n < count {
                Ok(tch::Device::Cuda(n))
            } else {
                Err(crate::pipeline::PipelineError::NoDevice { index: n, count }.into())
            }
        }
    }
}

/// How a device is written back to users and the results database.
pub fn describe(device: tch::Device) -> String {
    match device {
        tch::Device::Cuda(n) => format!("cuda:{n}"),
        _ => "cpu".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_always_resolves_and_absent_gpus_are_refused() {
        assert_eq!(resolve(DeviceChoice::Cpu).unwrap(), tch::Device::Cpu);
        let count = tch::Cuda::device_count() as usize;
        let auto = resolve(DeviceChoice::Auto).unwrap();
        assert_eq!(auto == tch::Device::Cpu, count == 0);
        let err = resolve(DeviceChoice::Cuda(count + 3)).unwrap_err();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains(&format!("cuda:{}", count + 3)), "{err}");
    }
}
