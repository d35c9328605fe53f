//! Real-time placement of the serving thread on a vehicle: pinned to one core, and a
//! `SCHED_FIFO` priority above every normal process. Both are optional, set in
//! `configs/runtime.toml`; when the OS refuses (no `CAP_SYS_NICE` or rtprio limit, a core
//! that does not exist) each refusal is returned with its reason, so the caller can say so
//! clearly and serve on without it.

use serde::{Deserialize, Serialize};

use crate::config::InvalidValue;

/// Where and how the serving thread runs (`[realtime]`; every key optional).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// Pin the serving thread to this CPU.
    pub cpu: Option<usize>,
    /// Run the serving thread under `SCHED_FIFO` at this priority (1-99).
    pub fifo_priority: Option<i32>,
}

/// A real-time setting the OS refused.
#[derive(Debug, thiserror::Error)]
pub enum RealtimeError {
    /// The thread could not be pinned.
    #[error("pinning the serving thread to CPU {cpu} was refused: {source}")]
    Pin {
        /// The CPU asked for.
        cpu: usize,
        /// The OS's answer.
        source: std::io::Error,
    },
    /// The priority could not be set.
    #[error(
        "SCHED_FIFO priority {priority} for the serving thread was refused: {source} (it needs CAP_SYS_NICE or an rtprio limit, see `ulimit -r`)"
    )]
    Priority {
        /// The priority asked for.
        priority: i32,
        /// The OS's answer.
        source: std::io::Error,
    },
}

impl RealtimeConfig {
    /// Checks the CPU fits a CPU set and the priority lies in 1..=99.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if let Some(cpu) = self.cpu
            && cpu >= 1024
        {
            return Err(InvalidValue::new(
                "realtime.cpu",
                format!("{cpu} is not a CPU number below 1024"),
            ));
        }
        if let Some(p) = self.fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err(InvalidValue::new(
                "realtime.fifo_priority",
                format!("{p} is not in 1..=99"),
            ));
        }
        Ok(())
    }

    /// Applies the settings to the calling thread; returns each one the OS refused.
    pub fn apply_to_current_thread(&self) -> Vec<RealtimeError> {
        let mut refused = Vec::new();
        if let Some(cpu) = self.cpu
            && let Err(source) = pin_current_thread(cpu)
        {
            refused.push(RealtimeError::Pin { cpu, source });
        }
        if let Some(priority) = self.fifo_priority
            && let Err(source) = fifo_current_thread(priority)
        {
            refused.push(RealtimeError::Priority { priority, source });
        }
        refused
    }
}

#[cfg(target_os = "linux")]
fn pin_current_thread(cpu: usize) -> std::io::Result<()> {
    // SAFETY: `set` is a plain bit set initialised by CPU_ZERO before use; the calls only
    // read it, and pid 0 names the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(target_os = "linux")]
fn fifo_current_thread(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param for the duration of the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// Gives the calling thread the lowest scheduling priority (nice 19), for work that must not
/// take CPU from serving: building and warming a model to swap in. Irreversible for the
/// thread without privileges, so call it on a thread made for that work. Threads it spawns
/// inherit the priority.
#[cfg(target_os = "linux")]
pub fn lower_current_thread_priority() -> std::io::Result<()> {
    // SAFETY: plain system calls on the calling thread's id; Linux keeps the nice value per
    // thread.
    let rc = unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Gives the calling thread the lowest scheduling priority (unsupported off Linux).
#[cfg(not(target_os = "linux"))]
pub fn lower_current_thread_priority() -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

#[cfg(not(target_os = "linux"))]
fn pin_current_thread(_cpu: usize) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

#[cfg(not(target_os = "linux"))]
fn fifo_current_thread(_priority: i32) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_values_name_their_key() {
        let bad = RealtimeConfig {
            cpu: Some(5000),
            fifo_priority: None,
        };
        assert_eq!(bad.validate().unwrap_err().key, "realtime.cpu");
        let bad = RealtimeConfig {
            cpu: None,
            fifo_priority: Some(0),
        };
        assert_eq!(bad.validate().unwrap_err().key, "realtime.fifo_priority");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_lowered_thread_runs_at_nice_19_and_its_spawner_keeps_its_priority() {
        let nice = || {
            // SAFETY: reads the calling thread's nice value.
            unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) }
        };
        let before = nice();
        let lowered = std::thread::spawn(move || {
            lower_current_thread_priority().unwrap();
            nice()
        })
        .join()
        .unwrap();
        assert_eq!(lowered, 19);
        assert_eq!(nice(), before);
    }

    #[test]
    fn pinning_to_cpu_0_works_and_a_missing_cpu_is_refused_with_its_number() {
        let ok = RealtimeConfig {
            cpu: Some(0),
            fifo_priority: None,
        };
        let refused = std::thread::spawn(move || ok.apply_to_current_thread())
            .join()
            .unwrap();
        assert!(refused.is_empty(), "{refused:?}");
        let missing = RealtimeConfig {
            cpu: Some(1000),
            fifo_priority: None,
        };
        let refused = std::thread::spawn(move || missing.apply_to_current_thread())
            .join()
            .unwrap();
        assert_eq!(refused.len(), 1);
        assert!(
            refused[0].to_string().contains("CPU 1000"),
            "{}",
            refused[0]
        );
    }
}
