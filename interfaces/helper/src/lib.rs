//! A second thread that joins in a job the caller is running, when it is free to.
//!
//! Work whose parts are independent — the camera's columns, the rows of the warping
//! search's product — can be done by two threads that take parts from a shared counter.
//! [`Helper::run`] posts a job to a thread kept for it, wakes that thread and runs the
//! job on the calling thread at once; when the caller's part is done, a job the helper
//! has not started yet is withdrawn, so a helper woken late (its core busy, or deep in
//! an idle state) costs the caller nothing, and one that started is waited for. The job
//! must share its work out itself, through atomics, so that it is complete whichever
//! threads ran it.
//!
//! No pool crate does this for borrowed data on a thread kept between calls without
//! blocking the caller until a pool thread starts (rayon's `join` from outside its pool
//! does), and both jobs are on the lockstep loop's critical path.
//!
//! ```
//! use std::sync::atomic::{AtomicUsize, Ordering};
//!
//! let helper = vg_helper::Helper::spawn("doc-helper").expect("a thread");
//! let (next, sum) = (AtomicUsize::new(0), AtomicUsize::new(0));
//! helper.run(&|| {
//!     loop {
//!         let k = next.fetch_add(1, Ordering::Relaxed);
//!         if k >= 100 {
//!             break;
//!         }
//!         sum.fetch_add(k, Ordering::Relaxed);
//!     }
//! });
//! assert_eq!(sum.load(Ordering::Relaxed), 4950);
//! ```

#![warn(missing_docs)]

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

/// An environment variable that sets a thread count (`VG_RENDER_THREADS`,
/// `VG_SEARCH_THREADS`) set to something other than 1 or 2.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadThreads {
    /// The variable.
    pub var: &'static str,
    /// What it was set to.
    pub value: String,
}

impl std::fmt::Display for BadThreads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={}: use 1 or 2", self.var, self.value)
    }
}

impl std::error::Error for BadThreads {}

/// The threads environment variable `var` asks for, 1 or 2 (`None`: it is not set): the
/// one reading of each such variable.
pub fn threads_asked(var: &'static str) -> Result<Option<usize>, BadThreads> {
    match std::env::var(var) {
        Ok(v) => match v.trim() {
            "1" => Ok(Some(1)),
            "2" => Ok(Some(2)),
            _ => Err(BadThreads { var, value: v }),
        },
        Err(_) => Ok(None),
    }
}

/// The threads `var` asks for, else 2 where the machine has two CPUs or more.
pub fn threads_from_env(var: &'static str) -> Result<usize, BadThreads> {
    Ok(threads_asked(var)?
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get().min(2))))
}

/// How long the caller spins for the helper to finish its part before it sleeps.
const SPIN_LIMIT: Duration = Duration::from_micros(200);

/// No job.
const IDLE: u8 = 0;
/// A job is posted and not yet taken.
const POSTED: u8 = 1;
/// The helper is running the job.
const TAKEN: u8 = 2;
/// The helper has finished the job and no longer touches it.
const DONE: u8 = 3;
/// The helper is to end.
const SHUTDOWN: u8 = 4;

/// The job as the helper sees it: a pointer to the caller's `&dyn Fn`.
type JobRef<'a> = &'a (dyn Fn() + Sync + 'a);

#[derive(Debug, Default)]
struct Shared {
    state: AtomicU8,
    /// Points to a [`JobRef`] on the caller's stack while the state is `POSTED` or
    /// `TAKEN`.
    job: AtomicPtr<()>,
    /// The thread to wake when the job is done.
    caller: Mutex<Option<Thread>>,
    /// The job panicked on the helper.
    panicked: AtomicBool,
    /// CPU time the helper spent on the last job it took, ns.
    cpu_ns: AtomicU64,
    /// A caller is in [`Helper::run`]: a second one at the same time runs its job
    /// alone, so that one job at a time is posted.
    busy: AtomicBool,
}

/// One thread kept to join in the caller's jobs (see the module docs).
#[derive(Debug)]
pub struct Helper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl Helper {
    /// Starts the helper thread, named `name` (as `top` and `perf` show it); `None` when
    /// the system will not start one (the caller then runs every job alone).
    pub fn spawn(name: &str) -> Option<Helper> {
        let shared = Arc::new(Shared::default());
        let theirs = Arc::clone(&shared);
        let thread = thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || serve(&theirs))
            .ok()?;
        Some(Helper {
            shared,
            thread: Some(thread),
        })
    }

    /// Runs `job` on this thread and, if the helper starts on it before this thread is
    /// done, on the helper too; returns when neither runs it any more, with the CPU
    /// time the helper spent on it, ns (0 if it did not take it). A panic of the job on
    /// the helper is raised here.
    pub fn run(&self, job: &(dyn Fn() + Sync)) -> u64 {
        let Some(thread) = &self.thread else {
            job();
            return 0;
        };
        if self.shared.busy.swap(true, Ordering::Acquire) {
            job();
            return 0;
        }
        let job_ref: JobRef<'_> = job;
        self.shared.panicked.store(false, Ordering::Release);
        self.shared.cpu_ns.store(0, Ordering::Release);
        *self
            .shared
            .caller
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = Some(thread::current());
        self.shared
            .job
            .store((&raw const job_ref).cast_mut().cast(), Ordering::Release);
        self.shared.state.store(POSTED, Ordering::Release);
        thread.thread().unpark();
        // Withdraws or waits for the helper's part even if the job panics here, so that
        // the helper never runs on after `job_ref` is gone; then lets the next caller in.
        let finish = Finish(&self.shared);
        job();
        finish.wait();
        let panicked = self.shared.panicked.load(Ordering::Acquire);
        let cpu_ns = self.shared.cpu_ns.load(Ordering::Acquire);
        drop(finish);
        if panicked {
            panic!("the helper's part of the job panicked");
        }
        cpu_ns
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        // `run` borrows `self`, so no job is posted now.
        self.shared.state.store(SHUTDOWN, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            thread.thread().unpark();
            // A helper that panicked outside a job has nothing left to say.
            let _ = thread.join();
        }
    }
}

/// Ends a posted job: withdraws it if the helper has not taken it, else waits until the
/// helper is done with it.
struct Finish<'a>(&'a Shared);

impl Drop for Finish<'_> {
    fn drop(&mut self) {
        self.wait();
        self.0.busy.store(false, Ordering::Release);
    }
}

impl Finish<'_> {
    /// Returns when the helper has no part in the job (at once if waited for before).
    fn wait(&self) {
        let state = &self.0.state;
        match state.compare_exchange(POSTED, IDLE, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) | Err(IDLE) => return,
            Err(_) => {}
        }
        // Taken: the helper is on its last part, a few microseconds when the job shares
        // its work out finely. Sleeping would cost the wake-up (50-150 µs on a virtual
        // machine whose vCPU goes idle), so spin for it, up to `SPIN_LIMIT` (the helper
        // may have lost its core), and only then sleep.
        let spin_from = Instant::now();
        while state.load(Ordering::Acquire) != DONE {
            if spin_from.elapsed() < SPIN_LIMIT {
                std::hint::spin_loop();
            } else {
                thread::park();
            }
        }
        state.store(IDLE, Ordering::Release);
    }
}

/// The helper thread: takes each posted job, runs it, says it is done.
fn serve(shared: &Shared) {
    loop {
        thread::park();
        match shared
            .state
            .compare_exchange(POSTED, TAKEN, Ordering::AcqRel, Ordering::Acquire)
        {
            Ok(_) => {
                let job = shared.job.load(Ordering::Acquire).cast::<JobRef<'_>>();
                // SAFETY: the caller stored a pointer to its `JobRef` before posting, and
                // does not return from `Helper::run` (nor unwind past its `Finish`) until
                // the state reads DONE, which only this thread sets, below, after its
                // last use of the job. The job is `Sync`, so running it here while the
                // caller runs it too is allowed.
                let job: JobRef<'_> = unsafe { *job };
                let cpu = vg_interfaces::time::thread_cpu_ns();
                if catch_unwind(AssertUnwindSafe(job)).is_err() {
                    shared.panicked.store(true, Ordering::Release);
                }
                shared.cpu_ns.store(
                    vg_interfaces::time::thread_cpu_ns().saturating_sub(cpu),
                    Ordering::Release,
                );
                let caller = shared
                    .caller
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .clone();
                shared.state.store(DONE, Ordering::Release);
                if let Some(caller) = caller {
                    caller.unpark();
                }
            }
            Err(SHUTDOWN) => return,
            // Woken for a job already withdrawn, or spuriously.
            Err(_) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    /// Runs a job of `parts` parts shared through a counter on `helper`, and checks that
    /// each part was done exactly once, whichever threads took it.
    fn assert_each_part_done_once(helper: &Helper, parts: usize) {
        let next = AtomicUsize::new(0);
        let done: Vec<AtomicUsize> = (0..parts).map(|_| AtomicUsize::new(0)).collect();
        helper.run(&|| {
            loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(slot) = done.get(k) else { break };
                slot.fetch_add(1, Ordering::Relaxed);
            }
        });
        assert!(done.iter().all(|d| d.load(Ordering::Relaxed) == 1));
    }

    /// Every part of a job shared through a counter is done exactly once, whichever
    /// threads took it, over many jobs.
    #[test]
    fn every_part_is_done_once_over_many_jobs() {
        let helper = Helper::spawn("test-helper").expect("a thread");
        for _ in 0..2000 {
            assert_each_part_done_once(&helper, 64);
        }
    }

    /// A job the helper takes is waited for: every thread that started it has finished
    /// it when `run` returns.
    #[test]
    fn a_taken_part_is_waited_for() {
        let helper = Helper::spawn("test-helper").expect("a thread");
        let mut helped = 0;
        for _ in 0..100 {
            let (started, finished) = (AtomicUsize::new(0), AtomicUsize::new(0));
            let cpu = helper.run(&|| {
                started.fetch_add(1, Ordering::Relaxed);
                // Long enough for a woken helper to start, even on a loaded machine.
                std::thread::sleep(std::time::Duration::from_millis(2));
                finished.fetch_add(1, Ordering::Relaxed);
            });
            let started = started.load(Ordering::Relaxed);
            assert_eq!(started, finished.load(Ordering::Relaxed));
            helped += usize::from(started == 2);
            // A part of 2 ms asleep costs the helper little CPU, but some.
            assert_eq!(started == 2, cpu > 0, "{started} threads, {cpu} ns");
        }
        assert!(
            helped > 0,
            "the helper never started within 2 ms in 100 jobs"
        );
    }

    /// Two callers at once: each job is done whole, the second caller's alone.
    #[test]
    fn two_callers_at_once_each_get_their_job_done() {
        let helper = Helper::spawn("test-helper").expect("a thread");
        std::thread::scope(|s| {
            for _ in 0..2 {
                s.spawn(|| {
                    for _ in 0..500 {
                        assert_each_part_done_once(&helper, 32);
                    }
                });
            }
        });
    }

    /// A panic on the helper reaches the caller, and the helper serves on.
    #[test]
    fn a_panic_on_the_helper_is_raised_by_the_caller() {
        let helper = Helper::spawn("test-helper").expect("a thread");
        let caller = thread::current().id();
        let mut raised = false;
        for _ in 0..200 {
            let result = catch_unwind(AssertUnwindSafe(|| {
                helper.run(&|| {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                    assert!(thread::current().id() == caller, "helper");
                });
            }));
            if result.is_err() {
                raised = true;
                break;
            }
        }
        assert!(raised, "the helper never started within 2 ms in 200 jobs");
        let ran = AtomicUsize::new(0);
        helper.run(&|| {
            ran.fetch_add(1, Ordering::Relaxed);
        });
        assert!(ran.load(Ordering::Relaxed) >= 1);
    }
}
