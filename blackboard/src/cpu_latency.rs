//! Holding a CPU wake-up latency request (Linux PM QoS, `/dev/cpu_dma_latency`).
//!
//! Every hop between processes wakes a sleeping one, and on an idle machine that first wakes the CPU it sleeps on.
//! A halted CPU (a VM's vCPU above all) takes tens to hundreds of microseconds to run again, which is most of a
//! write→trigger's latency here. A request for a wake-up latency of N µs keeps idle CPUs in states that wake
//! faster than N (polling, for 0): latency drops, and idle CPUs stay busy polling — more power on bare metal, a
//! busy vCPU to the host of a VM. So it is the operator's choice, off by default. The kernel keeps the request only
//! while the file stays open, so it ends with the process however the process ends, SIGKILL included.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The PM QoS device of the CPU wake-up latency.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// Why a request could not be made.
#[derive(Debug, thiserror::Error)]
#[error(
    "cannot request a CPU wake-up latency of {us} µs through {path}: {io}{hint}",
    path = path.display(),
    hint = if io.kind() == std::io::ErrorKind::PermissionDenied {
        " (it needs write access to the device: run as root, or grant it with a udev rule)"
    } else {
        ""
    }
)]
pub struct CpuLatencyError {
    /// The latency asked for.
    pub us: u32,
    /// The device.
    pub path: PathBuf,
    /// What the system said (in the message: it is the whole story).
    pub io: std::io::Error,
}

/// A held request; dropping it (or the process ending) withdraws it.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    us: u32,
    _device: File,
}

impl CpuLatencyRequest {
    /// Asks the kernel to keep every CPU's wake-up latency at most `us` microseconds while this value lives.
    pub fn hold(us: u32) -> Result<Self, CpuLatencyError> {
        Self::hold_at(Path::new(DEVICE), us)
    }

    fn hold_at(path: &Path, us: u32) -> Result<Self, CpuLatencyError> {
        let error = |io| CpuLatencyError {
            us,
            path: path.to_owned(),
            io,
        };
        // The value must be a signed 32-bit number in the machine's byte order.
        let value = i32::try_from(us).map_err(|_| {
            error(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "the latency must be at most 2,147,483,647 µs",
            ))
        })?;
        let mut device = File::options().write(true).open(path).map_err(error)?;
        device.write_all(&value.to_ne_bytes()).map_err(error)?;
        Ok(Self {
            us,
            _device: device,
        })
    }

    /// The latency held, µs.
    pub fn us(&self) -> u32 {
        self.us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let err =
            CpuLatencyRequest::hold_at(Path::new("/nonexistent/cpu_dma_latency"), 0).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("/nonexistent/cpu_dma_latency") && text.contains("0 µs"),
            "{text}"
        );
    }

    #[test]
    fn a_read_only_device_names_the_fix() {
        let device = tempfile::NamedTempFile::new().unwrap();
        let path = device.path();
        std::fs::write(path, [0u8; 4]).unwrap();
        let mut perms = device.as_file().metadata().unwrap().permissions();
        perms.set_readonly(true);
        device.as_file().set_permissions(perms).unwrap();
        match CpuLatencyRequest::hold_at(path, 5) {
            // root may write a read-only file; then the value must be what was asked.
            Ok(r) => {
                assert_eq!(r.us(), 5);
                drop(r);
                assert_eq!(std::fs::read(path).unwrap(), 5i32.to_ne_bytes());
            }
            Err(e) => assert!(e.to_string().contains("udev rule"), "{e}"),
        }
    }
}
