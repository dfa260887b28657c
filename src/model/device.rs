//! Which burn device the trainer and a loaded policy run on (issue 10 "Backends"): `cpu` (burn's
//! `flex`, always built) or a GPU behind a cargo feature (`cuda`: `cargo build --release
//! --features cuda`, CUDA's driver library loaded at run time; `wgpu`: Vulkan / Metal through
//! wgpu). A GPU name in a build without its feature is an error that says how to build it, never
//! a silent fallback to the CPU.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;

use super::ModelError;

/// A device by name: `cpu`, `cuda` (= `cuda:0`), `cuda:N`, `wgpu`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    #[default]
    Cpu,
    Cuda(usize),
    Wgpu,
}

impl FromStr for DeviceChoice {
    type Err = ModelError;

    fn from_str(s: &str) -> Result<DeviceChoice, ModelError> {
        let bad =
            || ModelError::Config(format!("device {s:?}: expected cpu, cuda, cuda:N or wgpu"));
        match s {
            "cpu" => Ok(DeviceChoice::Cpu),
            "cuda" => Ok(DeviceChoice::Cuda(0)),
            "wgpu" => Ok(DeviceChoice::Wgpu),
            _ => {
                let index = s.strip_prefix("cuda:").ok_or_else(bad)?;
                index.parse().map(DeviceChoice::Cuda).map_err(|_| bad())
            }
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceChoice::Cpu => f.write_str("cpu"),
            DeviceChoice::Cuda(i) => write!(f, "cuda:{i}"),
            DeviceChoice::Wgpu => f.write_str("wgpu"),
        }
    }
}

impl DeviceChoice {
    /// The burn device; a GPU this build has no feature for is refused.
    pub fn device(self) -> Result<Device, ModelError> {
        match self {
            DeviceChoice::Cpu => Ok(Device::flex()),
            DeviceChoice::Cuda(index) => cuda(index),
            DeviceChoice::Wgpu => wgpu(),
        }
    }
}

#[cfg(feature = "cuda")]
fn cuda(index: usize) -> Result<Device, ModelError> {
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda(index: usize) -> Result<Device, ModelError> {
    Err(not_built(&format!("cuda:{index}"), "cuda"))
}

#[cfg(feature = "wgpu")]
fn wgpu() -> Result<Device, ModelError> {
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu() -> Result<Device, ModelError> {
    Err(not_built("wgpu", "wgpu"))
}

#[cfg(any(not(feature = "cuda"), not(feature = "wgpu")))]
fn not_built(device: &str, feature: &str) -> ModelError {
    ModelError::Config(format!(
        "device {device}: this canopy was built without the `{feature}` feature \
         (cargo build --release --features {feature})"
    ))
}

#[cfg(test)]
mod tests {
    use super::DeviceChoice;

    #[test]
    fn names_parse_and_print_back() {
        for (s, d) in [
            ("cpu", DeviceChoice::Cpu),
            ("cuda:0", DeviceChoice::Cuda(0)),
            ("cuda:3", DeviceChoice::Cuda(3)),
            ("wgpu", DeviceChoice::Wgpu),
        ] {
            assert_eq!(s.parse::<DeviceChoice>().unwrap(), d);
            assert_eq!(d.to_string(), s);
        }
        assert_eq!(
            "cuda".parse::<DeviceChoice>().unwrap(),
            DeviceChoice::Cuda(0)
        );
        for bad in ["gpu", "cuda:", "cuda:x", "CPU", ""] {
            let e = bad.parse::<DeviceChoice>().unwrap_err().to_string();
            assert!(e.contains("expected cpu, cuda, cuda:N or wgpu"), "{e}");
        }
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn a_gpu_without_its_feature_is_refused_with_the_build_command() {
        let e = DeviceChoice::Cuda(1).device().unwrap_err().to_string();
        assert!(e.contains("cuda:1") && e.contains("--features cuda"), "{e}");
    }
}
