//! Keeping the idle CPUs polling for a while: the kernel's CPU latency QoS
//! (`/dev/cpu_dma_latency`).
//!
//! A sample wakes its subscriber on some CPU, and that CPU is often idle. An idle CPU
//! that has halted comes back only when the hardware's sleep state, or the
//! hypervisor, lets it: on the 2-vCPU virtual machines this project is measured on,
//! 50–150 µs (README, "The loop's transport"). While some process holds a CPU latency
//! request of 0 µs, the kernel's cpuidle governor keeps every idle CPU in its polling
//! state, where a woken task runs at once. The process that waits pays nothing: it
//! blocks as it always does, and the polling is the idle loop's, on CPUs that had
//! nothing to run. The cost is power (a polling CPU never sleeps), so
//! [`ArrivalSpin`](crate::spin::ArrivalSpin) holds the request only around the time a
//! sample is due. A request lives as long as the file it was written to is open: the
//! kernel lifts it when the holder closes it, or dies.
//!
//! The device is root's (mode 0600) on most systems; where it cannot be opened,
//! [`CpuLatency::open`] says why and the caller chooses what to do instead.

use std::fs::{File, OpenOptions};
use std::io::Write;

/// The kernel's interface to CPU latency requests.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// The value that constrains nothing (the kernel's `PM_QOS_CPU_LATENCY_DEFAULT_VALUE`,
/// 2 s), µs.
const NO_CONSTRAINT_US: i32 = 2_000_000_000;

/// One CPU latency request of this process, constraining nothing until held.
#[derive(Debug)]
pub struct CpuLatency {
    file: File,
    held: bool,
}

impl CpuLatency {
    /// Opens a request ([`DEVICE`]); the kernel adds it constraining nothing.
    pub fn open() -> std::io::Result<CpuLatency> {
        let file = OpenOptions::new().write(true).open(DEVICE)?;
        Ok(CpuLatency { file, held: false })
    }

    /// Opens a request and holds it at `us` µs until it is dropped (0: idle CPUs poll).
    pub fn request(us: u32) -> std::io::Result<CpuLatency> {
        let mut request = CpuLatency::open()?;
        request.set(i32::try_from(us).unwrap_or(NO_CONSTRAINT_US))?;
        request.held = true;
        Ok(request)
    }

    /// Asks that idle CPUs poll (a wake-up latency of 0 µs) until [`CpuLatency::release`].
    pub fn hold(&mut self) -> std::io::Result<()> {
        if !self.held {
            self.set(0)?;
            self.held = true;
        }
        Ok(())
    }

    /// Lifts the request: idle CPUs may sleep again.
    pub fn release(&mut self) -> std::io::Result<()> {
        if self.held {
            // Held until the kernel has taken the new value: a failed write is tried
            // again by the next release, never forgotten as lifted.
            self.set(NO_CONSTRAINT_US)?;
            self.held = false;
        }
        Ok(())
    }

    /// Whether the request is held.
    pub fn held(&self) -> bool {
        self.held
    }

    /// The latency the kernel keeps to now, the least of every process's requests, µs
    /// ([`DEVICE`] read as one native-endian `i32`).
    pub fn current_us() -> std::io::Result<i32> {
        let mut bytes = [0u8; 4];
        std::io::Read::read_exact(&mut File::open(DEVICE)?, &mut bytes)?;
        Ok(i32::from_ne_bytes(bytes))
    }

    /// The kernel takes a request's new value as one native-endian `i32`, µs.
    fn set(&mut self, us: i32) -> std::io::Result<()> {
        self.file.write_all(&us.to_ne_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_is_held_and_released_or_the_device_says_why_not() {
        match CpuLatency::open() {
            Ok(mut request) => {
                assert!(!request.held());
                // Holding twice writes once; releasing lifts it.
                for _ in 0..2 {
                    assert!(request.hold().is_ok());
                    assert!(request.held());
                    // The kernel keeps the least of all requests: 0 while this one holds.
                    assert_eq!(CpuLatency::current_us().ok(), Some(0));
                }
                assert!(request.release().is_ok());
                assert!(!request.held());
            }
            // Not root, or no such device (a container): the error names the cause.
            Err(e) => assert!(matches!(
                e.kind(),
                std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::NotFound
            )),
        }
    }
}
