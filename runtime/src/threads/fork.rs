//! Two-way fork-join for the hot path's data-parallel stages (projection, argmax, kNN):
//! [`Fork::join`] runs one half of the work on the calling thread and the other half
//! elsewhere, and returns when both are done.
//!
//! [`Serial`] runs both halves in turn (training, evaluation, tests). [`Helper`] owns one
//! parked thread, started once at set-up, so that the serving thread can use the second
//! core without spawning threads, allocating or taking a lock per scan: the hand-over is one
//! atomic store and one `unpark` each way (a futex on Linux).

use std::cell::UnsafeCell;
use std::panic::{self, AssertUnwindSafe};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::thread::{self, JoinHandle, Thread};

/// Something that can run two closures, possibly in parallel.
pub trait Fork {
    /// Runs `a` on this thread and `b` wherever the fork puts it; returns `a`'s result once
    /// both have finished. Panics if `b` panicked.
    fn join<RA>(&mut self, a: impl FnOnce() -> RA, b: impl FnOnce() + Send) -> RA;
}

/// Runs both halves on the calling thread, `b` first.
#[derive(Debug, Clone, Copy, Default)]
pub struct Serial;

impl Fork for Serial {
    fn join<RA>(&mut self, a: impl FnOnce() -> RA, b: impl FnOnce() + Send) -> RA {
        b();
        a()
    }
}

/// A helper when there is one, else serial.
impl Fork for Option<Helper> {
    fn join<RA>(&mut self, a: impl FnOnce() -> RA, b: impl FnOnce() + Send) -> RA {
        match self {
            Some(helper) => helper.join(a, b),
            None => Serial.join(a, b),
        }
    }
}

const IDLE: u8 = 0;
const WORK: u8 = 1;
const DONE: u8 = 2;
const EXIT: u8 = 3;

/// Iterations the caller spins before parking while it waits for the helper's half, and the
/// helper after a job before it parks.
const SPINS: u32 = 2_000;

/// A type-erased pointer to the caller's closure; valid while the state is `WORK`.
type Job = *mut (dyn FnMut() + Send + 'static);

struct Shared {
    state: AtomicU8,
    /// Written by the caller before it publishes `WORK`, taken by the helper after.
    job: UnsafeCell<Option<Job>>,
    /// The thread to wake when the helper's half is done; same protocol as `job`.
    caller: UnsafeCell<Option<Thread>>,
    panicked: AtomicBool,
}

// SAFETY: `job` and `caller` are only touched by one side at a time: by the caller while the
// state is IDLE (before its Release store of WORK) and by the helper while it is WORK (after
// its Acquire load, before its Release store of DONE). The closure behind `job` is `Send`.
unsafe impl Sync for Shared {}
// SAFETY: as above; the fields are plain data and a `Thread` handle.
unsafe impl Send for Shared {}

/// A helper thread for [`Fork::join`], parked between jobs.
pub struct Helper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Helper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Helper").finish_non_exhaustive()
    }
}

impl Helper {
    /// Starts the helper thread, named `name`.
    pub fn spawn(name: &str) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            state: AtomicU8::new(IDLE),
            job: UnsafeCell::new(None),
            caller: UnsafeCell::new(None),
            panicked: AtomicBool::new(false),
        });
        let worker = shared.clone();
        let thread = thread::Builder::new()
            .name(name.to_string())
            .spawn(move || serve_jobs(&worker))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    fn wake(&self) {
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }
}

fn serve_jobs(shared: &Shared) {
    // After a job the helper spins a while before it parks: the stages fork several times in
    // a row, and waking a parked thread costs a system call and a scheduler round.
    let mut idle = SPINS;
    loop {
        match shared.state.load(Ordering::Acquire) {
            WORK => {
                // SAFETY: the caller wrote both cells before its Release store of WORK, which
                // the Acquire load above saw, and leaves them alone until it sees DONE.
                let (job, caller) =
                    unsafe { ((*shared.job.get()).take(), (*shared.caller.get()).take()) };
                if let Some(job) = job {
                    // SAFETY: the caller keeps the closure alive and unaliased until DONE.
                    let run = AssertUnwindSafe(|| unsafe { (*job)() });
                    let failed = panic::catch_unwind(run).is_err();
                    shared.panicked.store(failed, Ordering::Relaxed);
                }
                shared.state.store(DONE, Ordering::Release);
                if let Some(caller) = caller {
                    caller.unpark();
                }
                idle = 0;
            }
            EXIT => return,
            _ if idle < SPINS => {
                idle += 1;
                std::hint::spin_loop();
            }
            _ => thread::park(),
        }
    }
}

/// Waits, also while unwinding from the caller's half, until the helper has finished the
/// job: the job borrows the caller's stack.
struct AwaitDone<'a>(&'a Shared);

impl Drop for AwaitDone<'_> {
    fn drop(&mut self) {
        let mut spins = 0;
        while self.0.state.load(Ordering::Acquire) != DONE {
            if spins < SPINS {
                spins += 1;
                std::hint::spin_loop();
            } else {
                thread::park();
            }
        }
        self.0.state.store(IDLE, Ordering::Relaxed);
    }
}

impl Fork for Helper {
    fn join<RA>(&mut self, a: impl FnOnce() -> RA, b: impl FnOnce() + Send) -> RA {
        let mut b = Some(b);
        let mut call = move || {
            if let Some(b) = b.take() {
                b();
            }
        };
        let job: *mut (dyn FnMut() + Send + '_) = &mut call;
        // SAFETY: only the lifetime is erased. `AwaitDone` below keeps this frame (and so
        // `call`) alive until the helper has stored DONE, on return and on unwind alike.
        let job: Job = unsafe { std::mem::transmute(job) };
        // SAFETY: the state is IDLE (`&mut self`, and every join ends in IDLE), so the helper
        // does not touch the cells now.
        unsafe {
            *self.shared.job.get() = Some(job);
            *self.shared.caller.get() = Some(thread::current());
        }
        self.shared.panicked.store(false, Ordering::Relaxed);
        self.shared.state.store(WORK, Ordering::Release);
        self.wake();
        let wait = AwaitDone(&self.shared);
        let result = a();
        drop(wait);
        assert!(
            !self.shared.panicked.swap(false, Ordering::Relaxed),
            "the helper thread's half of the work panicked"
        );
        result
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        self.shared.state.store(EXIT, Ordering::Release);
        self.wake();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn halves(fork: &mut impl Fork, data: &mut [u64]) -> u64 {
        let mid = data.len() / 2;
        let (left, right) = data.split_at_mut(mid);
        fork.join(
            || {
                left.iter_mut().for_each(|v| *v *= 2);
                left.iter().sum::<u64>()
            },
            || right.iter_mut().for_each(|v| *v += 1),
        )
    }

    #[test]
    fn both_halves_run_and_the_result_is_the_callers() {
        let mut helper = Helper::spawn("fork-test").unwrap();
        for round in 0..1000u64 {
            let mut data: Vec<u64> = (0..10).map(|i| i + round).collect();
            let mut serial = data.clone();
            let sum = halves(&mut helper, &mut data);
            assert_eq!(sum, halves(&mut Serial, &mut serial));
            assert_eq!(data, serial);
        }
    }

    #[test]
    fn the_helper_runs_on_another_thread() {
        let mut helper = Helper::spawn("fork-test").unwrap();
        let here = thread::current().id();
        let mut there = None;
        helper.join(|| (), || there = Some(thread::current().id()));
        assert_ne!(there, Some(here));
        assert!(there.is_some());
    }

    #[test]
    fn a_panicking_half_is_reported_and_the_helper_stays_usable() {
        let mut helper = Helper::spawn("fork-test").unwrap();
        let failed = panic::catch_unwind(AssertUnwindSafe(|| {
            helper.join(|| (), || panic!("boom"));
        }));
        assert!(failed.is_err());
        let mut ran = false;
        helper.join(|| (), || ran = true);
        assert!(ran);
    }

    #[test]
    fn a_helper_can_move_to_another_thread() {
        let mut helper = Helper::spawn("fork-test").unwrap();
        let mut data = vec![1u64; 8];
        let sum = thread::spawn(move || halves(&mut helper, &mut data))
            .join()
            .unwrap();
        assert_eq!(sum, 8);
    }
}
