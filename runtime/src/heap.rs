//! The heap policy of a serving process: memory a scan frees stays with the process for the
//! next scan, instead of going back to the OS and being faulted in again.
//!
//! Each network run allocates its intermediate tensors (tract's and the engine's convolutions'
//! outputs, 1-8 MB each) and frees them. glibc's default policy maps blocks this large
//! separately and unmaps them on free, or trims the top of the heap when enough is free at
//! once; the next run then takes a page fault for every 4 KiB it writes. Measured with
//! `perf stat -e page-faults target/release/lidarseg bench --scans 150 --rate 1000` on the
//! default bundle: about 5,200 faults a scan and backbone p50 11.5 ms under the default
//! policy, about 0 and 6.6 ms under this one (`runtime/results/tract-speed/README.md`).
//!
//! [`retain_freed_memory`] fixes both thresholds, which also turns off glibc's own adaptation
//! of them. It is process-wide, so the binaries call it once at start-up; the library never
//! calls it on its own.

/// Blocks up to this size come from the heap, which is never trimmed (glibc's largest
/// allowed mmap threshold on 64-bit, 32 MiB: above every tensor of the shipped networks).
pub const MMAP_THRESHOLD_BYTES: i32 = 32 << 20;

/// Why the heap policy could not be set.
#[derive(Debug, thiserror::Error)]
pub enum HeapError {
    /// glibc refused a `mallopt` setting.
    #[error("glibc refused mallopt({parameter}, {value})")]
    Refused {
        /// The setting's name.
        parameter: &'static str,
        /// The value asked for.
        value: i32,
    },
}

/// Keeps freed memory in the process: blocks below [`MMAP_THRESHOLD_BYTES`] come from the
/// heap and the heap is never trimmed. Returns whether the policy applies here: `true` with
/// glibc, `false` with another C library, where nothing is changed.
pub fn retain_freed_memory() -> Result<bool, HeapError> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let settings = [
            (
                "M_MMAP_THRESHOLD",
                libc::M_MMAP_THRESHOLD,
                MMAP_THRESHOLD_BYTES,
            ),
            ("M_TRIM_THRESHOLD", libc::M_TRIM_THRESHOLD, i32::MAX),
        ];
        for (parameter, key, value) in settings {
            // SAFETY: mallopt only changes the allocator's thresholds; any value is allowed
            // and a refused one returns 0.
            if unsafe { libc::mallopt(key, value) } != 1 {
                return Err(HeapError::Refused { parameter, value });
            }
        }
        Ok(true)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        Ok(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_policy_is_accepted_where_it_applies() {
        let applies = retain_freed_memory().unwrap();
        assert_eq!(applies, cfg!(all(target_os = "linux", target_env = "gnu")));
    }
}
