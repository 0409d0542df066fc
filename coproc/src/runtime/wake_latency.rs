//! Keeping the CPUs out of deep idle while a robot streams.
//!
//! Every pose wakes the gateway, fusion and publish in turn. A core with nothing to run halts,
//! and waking a halted core costs from tens of µs on bare x86 to milliseconds on a VM, whose
//! host must schedule the halted vCPU again. Linux's PM QoS interface lets a process cap that
//! cost for as long as it keeps `/dev/cpu_dma_latency` open (it is what `cyclictest` does): with
//! a cap of 0 µs, idle cores poll instead of halting. On x86 that costs power, so the gateway
//! holds the cap only while samples arrive; ARM boards idle in WFI either way. Measured on the
//! development VM: see the README ("Latency and CPU cores").

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};

/// The kernel's PM QoS device for CPU wake-up latency.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// A held (or not yet held) cap on every CPU's wake-up latency.
#[derive(Debug, Default)]
pub struct WakeLatencyCap {
    /// Open while the cap is held; closing the device drops the request.
    device: Option<File>,
}

impl WakeLatencyCap {
    /// Not held.
    pub fn new() -> Self {
        Self::default()
    }

    pub fn is_held(&self) -> bool {
        self.device.is_some()
    }

    /// Caps wake-up latency at 0 µs until [`release`](Self::release) or drop. Holding twice is
    /// a no-op. Fails without write access to [`DEVICE`]: root's, unless
    /// granted (deploy's systemd unit gives it to the service's group).
    pub fn hold(&mut self) -> io::Result<()> {
        if self.device.is_some() {
            return Ok(());
        }
        let mut device = OpenOptions::new().write(true).open(DEVICE)?;
        // The device takes the cap in µs as a native-endian s32.
        device.write_all(&0i32.to_ne_bytes())?;
        self.device = Some(device);
        Ok(())
    }

    /// Lets the CPUs idle as deeply as they like again.
    pub fn release(&mut self) {
        self.device = None;
    }
}

/// The cap in force on this machine, over all processes' requests (µs; the kernel's "no cap"
/// is 2 000 s). Reading needs the same access as holding.
pub fn current_cap_us() -> io::Result<i32> {
    let mut value = [0u8; 4];
    File::open(DEVICE)?.read_exact(&mut value)?;
    Ok(i32::from_ne_bytes(value))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holding_sets_the_machine_cap_to_zero_or_says_why_not() {
        let mut cap = WakeLatencyCap::new();
        match cap.hold() {
            Ok(()) => {
                assert!(cap.is_held());
                // Other processes' requests can only lower the minimum, and ours is 0.
                assert_eq!(current_cap_us().unwrap(), 0);
                cap.hold().unwrap();
                cap.release();
                assert!(!cap.is_held());
            }
            Err(e) => {
                // No access (not root, or no such device): a clear error, and nothing held.
                assert!(
                    matches!(
                        e.kind(),
                        io::ErrorKind::PermissionDenied | io::ErrorKind::NotFound
                    ),
                    "{e}"
                );
                assert!(!cap.is_held());
            }
        }
    }
}
