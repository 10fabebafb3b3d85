//! A bounded spin before blocking, started from the time the next sample is expected.
//!
//! Waking a blocked process costs tens of microseconds on an idle machine (the event's
//! socket, the scheduler, a halted core coming back); a process already running when
//! the sample lands sees it within a microsecond. Spinning from the moment a process
//! blocks would expire long before the next 30 Hz frame, so [`ArrivalSpin`] learns the
//! interval between its main input's samples, blocks until just before the next one
//! is due, and only then spins, for at most `--spin-us` (and never for more than an
//! eighth of the interval on each side of the expected time, so that spinning costs at
//! most a quarter of a core). While it spins it yields the core to any other runnable
//! thread on each turn, so that it never starves the stage that produces its input. A
//! sample that is late, or a loop whose samples come at no regular interval, falls back
//! to the plain blocking wait.
//!
//! [`SpinMode::Idle`] spends the same window differently: the stage blocks as it would
//! without spinning, and for the window asks the kernel to keep every idle CPU polling
//! instead of halting ([`crate::idle`]), so that the wake-up is a polling CPU's rather
//! than a halted one's. The stage takes no CPU time for it, and so none from the stage
//! before it; the price is the idle CPUs' power while the window lasts.
//!
//! ```
//! use std::time::{Duration, Instant};
//! use vg_node::spin::ArrivalSpin;
//!
//! let mut spin = ArrivalSpin::new(400);
//! let t0 = Instant::now();
//! for k in 0..8u32 {
//!     spin.arrived(t0 + Duration::from_millis(33) * k);
//! }
//! // The next sample is expected one interval after the last.
//! assert_eq!(spin.expected(), Some(t0 + Duration::from_millis(33) * 8));
//! ```

use std::time::{Duration, Instant};

use crate::bus::{BusError, Waiter, wait, wait_timeout};

/// Intervals remembered to estimate the period (their median).
const HISTORY: usize = 16;

/// Intervals needed before the period is trusted.
const MIN_INTERVALS: usize = 4;

/// Intervals longer than this are pauses, not the period, µs.
const MAX_INTERVAL_US: u64 = 1_000_000;

/// A timed wait that returns this much before its timeout was woken by a sample.
const EARLY: Duration = Duration::from_micros(200);

/// The longest spin window a flag may ask for, µs.
pub const MAX_SPIN_US: u32 = 10_000;

/// How a stage spends its window around a sample's expected arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpinMode {
    /// The stage spins on its input, yielding the core on each turn: its own CPU time.
    #[default]
    Yield,
    /// The stage blocks, and the idle CPUs poll for the window (the kernel's CPU
    /// latency QoS, [`crate::idle`]; needs write access to `/dev/cpu_dma_latency`,
    /// without which the stage spins as `yield` and says so).
    Idle,
}

impl SpinMode {
    /// The name flags and launch files give it.
    pub fn name(self) -> &'static str {
        match self {
            SpinMode::Yield => "yield",
            SpinMode::Idle => "idle",
        }
    }
}

/// The `--spin-us` and `--spin-mode` flags of the loop's stages (`vg-unwarp`,
/// `vg-homing`, `vg-graph`).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct SpinArgs {
    /// Spin for the next input sample for up to this many µs around the time it is due
    /// (0: block; realtime loops only, docs/launch.md "Spinning").
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=i64::from(MAX_SPIN_US)))]
    pub spin_us: u32,
    /// How the window is spent: `yield` spins in the stage, yielding the core on each
    /// turn; `idle` blocks and keeps the idle CPUs polling for the window (CPU latency
    /// QoS, `/dev/cpu_dma_latency`).
    #[arg(long, value_enum, default_value_t = SpinMode::Yield)]
    pub spin_mode: SpinMode,
}

/// Sets the calling thread's timer slack to 1 ns, so that its timed sleeps end when
/// asked rather than up to 50 µs later (Linux's default slack). Soft: where it cannot,
/// sleeps only end later.
pub fn precise_timers() {
    let _ = nix::sys::prctl::set_timerslack(1);
}

/// Spinning for one input: learns its arrival period and spins around the expected
/// arrival of the next sample (see the module's documentation).
#[derive(Debug)]
pub struct ArrivalSpin {
    window: Duration,
    /// Whether this process may run on one CPU only ([`ArrivalSpin::hand_over`]).
    one_cpu: bool,
    /// With [`SpinMode::Idle`], the request that keeps idle CPUs polling.
    latency: Option<crate::idle::CpuLatency>,
    last: Option<Instant>,
    intervals: [u64; HISTORY],
    filled: usize,
    next: usize,
    spun: Duration,
    caught: u64,
    missed: u64,
}

impl ArrivalSpin {
    /// A spinner whose window is `spin_us` wide around each expected arrival (0: never
    /// spins, every wait blocks). With a window, the calling thread's timer slack is set
    /// to 1 ns, so that the timed wait before the window ends when asked (the default
    /// slack of 50 µs would eat a small window).
    pub fn new(spin_us: u32) -> ArrivalSpin {
        let spin_us = spin_us.min(MAX_SPIN_US);
        if spin_us > 0 {
            precise_timers();
        }
        ArrivalSpin {
            window: Duration::from_micros(u64::from(spin_us)),
            one_cpu: spin_us > 0 && on_one_cpu(),
            latency: None,
            last: None,
            intervals: [0; HISTORY],
            filled: 0,
            next: 0,
            spun: Duration::ZERO,
            caught: 0,
            missed: 0,
        }
    }

    /// A spinner as a stage's flags ask for it. With [`SpinMode::Idle`] and a window, it
    /// opens its CPU latency request; where it cannot, it says so in one line and
    /// spins as [`SpinMode::Yield`].
    pub fn from_args(args: SpinArgs) -> ArrivalSpin {
        let mut spin = ArrivalSpin::new(args.spin_us);
        if args.spin_mode == SpinMode::Idle && !spin.window.is_zero() {
            match crate::idle::CpuLatency::open() {
                Ok(request) => spin.latency = Some(request),
                Err(e) => tracing::warn!(
                    "--spin-mode idle: {}: {e}; spinning as `yield` instead",
                    crate::idle::DEVICE
                ),
            }
        }
        spin
    }

    /// How this spinner spends its window.
    pub fn mode(&self) -> SpinMode {
        if self.latency.is_some() {
            SpinMode::Idle
        } else {
            SpinMode::Yield
        }
    }

    /// Whether this spinner holds its CPU latency request now (only while it waits
    /// inside a window).
    pub fn holding(&self) -> bool {
        self.latency
            .as_ref()
            .is_some_and(crate::idle::CpuLatency::held)
    }

    /// The main input's sample is in: its receipt (the wall and CPU clocks a stage's
    /// hop starts from) and its arrival recorded, as every stage of the loop takes it.
    pub fn received(&mut self) -> vg_interfaces::Receipt {
        let receipt = vg_interfaces::Receipt::now();
        self.arrived(Instant::now());
        receipt
    }

    /// Records that a sample of the main input arrived at `at`.
    pub fn arrived(&mut self, at: Instant) {
        if let Some(last) = self.last {
            let us = at.saturating_duration_since(last).as_micros() as u64;
            if us > 0 && us <= MAX_INTERVAL_US {
                self.intervals[self.next] = us;
                self.next = (self.next + 1) % HISTORY;
                self.filled = (self.filled + 1).min(HISTORY);
            }
        }
        self.last = Some(at);
    }

    /// The median of the intervals seen, once there are enough of them.
    pub fn period(&self) -> Option<Duration> {
        if self.filled < MIN_INTERVALS {
            return None;
        }
        let mut seen = self.intervals[..self.filled].to_vec();
        seen.sort_unstable();
        Some(Duration::from_micros(seen[self.filled / 2]))
    }

    /// When the next sample is expected: one period after the last.
    pub fn expected(&self) -> Option<Instant> {
        Some(self.last? + self.period()?)
    }

    /// The window around `expected` this spinner would spin in.
    fn window(&self) -> Option<(Instant, Instant)> {
        if self.window.is_zero() {
            return None;
        }
        let expected = self.expected()?;
        let half = (self.window / 2).min(self.period()? / 8);
        Some((expected.checked_sub(half)?, expected + half))
    }

    /// Waits until something attached to `waitset` may be ready, as
    /// [`wait`] does (`Ok(false)`: asked to stop), spinning on
    /// `ready` inside the window around the main input's expected arrival. `ready`
    /// says whether an input has a sample
    /// ([`Subscriber::has_samples`](crate::bus::Subscriber::has_samples)): the main one,
    /// or any the caller wants taken as it comes (a frame's other parts). The caller
    /// receives from every input after it returns, as after a plain wait, and
    /// [`ArrivalSpin::arrived`] says when the main input's sample came.
    pub fn wait(&mut self, waitset: &Waiter, ready: impl Fn() -> bool) -> Result<bool, BusError> {
        let Some((start, end)) = self.window() else {
            return wait(waitset);
        };
        let now = Instant::now();
        if now >= end {
            // Late, or the loop has paused: nothing to spin for.
            return wait(waitset);
        }
        if now < start {
            // The WaitSet's timeout is epoll's, which rounds up to the next millisecond:
            // wait on it for the whole milliseconds that end before the window, then
            // sleep the rest precisely.
            let coarse =
                Duration::from_millis(((start - now).as_millis() as u64).saturating_sub(1));
            if !coarse.is_zero() {
                if !wait_timeout(waitset, coarse)? {
                    return Ok(false);
                }
                if ready() || Instant::now() + EARLY < now + coarse {
                    // Woken before its time: this input early, or another one.
                    return Ok(true);
                }
            }
            std::thread::sleep(start.saturating_duration_since(Instant::now()));
        }
        if let Some(latency) = self.latency.as_mut() {
            let (held, outcome) = idle_window(latency, waitset, end, ready);
            self.spun += held;
            return match outcome? {
                Outcome::Stop => Ok(false),
                Outcome::Caught => {
                    self.caught += 1;
                    Ok(true)
                }
                Outcome::Other => Ok(true),
                Outcome::Missed => {
                    self.missed += 1;
                    wait(waitset)
                }
            };
        }
        // The spin's cost is the CPU time it takes, by the thread's own clock: a turn
        // that yields the core, or a spinner preempted on a loaded machine, costs
        // nothing, and wall time would count it.
        let began = vg_interfaces::time::thread_cpu_ns();
        let spent =
            || Duration::from_nanos(vg_interfaces::time::thread_cpu_ns().saturating_sub(began));
        while Instant::now() < end {
            if ready() {
                self.spun += spent();
                self.caught += 1;
                return Ok(true);
            }
            // Give the core to whatever else is runnable on it — on 2 cores, the stage
            // that is about to send the sample: a spinner that held the core would
            // delay the very sample it waits for.
            let _ = nix::sched::sched_yield();
        }
        self.spun += spent();
        self.missed += 1;
        wait(waitset)
    }

    /// After this stage sent its sample: in a process pinned to one CPU, with a
    /// `yield` window, gives the core up once, so that a stage pinned beside it and
    /// spinning for that sample takes it now, not after the rest of this stage's turn
    /// and its way into the next wait; with nothing else runnable here, it is back at
    /// once. Elsewhere it does nothing: an unpinned next stage may run on another CPU,
    /// and a yield only reorders this one's queue (homing's hop in `launch/sim.toml`
    /// was 34–43 µs with it, 17–18 without; README, "The loop's transport").
    pub fn hand_over(&self) {
        if self.one_cpu && self.latency.is_none() {
            let _ = nix::sched::sched_yield();
        }
    }

    /// The window's cost so far: with [`SpinMode::Yield`], the CPU time spent spinning
    /// (the thread's CPU clock); with [`SpinMode::Idle`], the wall time the idle CPUs
    /// were kept polling for this stage.
    pub fn spun(&self) -> Duration {
        self.spun
    }

    /// Samples found while spinning, and windows that ended without one.
    pub fn outcomes(&self) -> (u64, u64) {
        (self.caught, self.missed)
    }
}

/// The CPUs process (or thread) `pid` may run on, in ascending order; `pid` 0 is the
/// calling thread. `None` when the kernel does not say (no such process, or not ours to
/// ask about). The one reader of an affinity mask: the spin's one-CPU test and the
/// launcher's check of a `cpu` key both use it.
pub fn cpus_of(pid: u32) -> Option<Vec<usize>> {
    let pid = nix::unistd::Pid::from_raw(i32::try_from(pid).ok()?);
    let set = nix::sched::sched_getaffinity(pid).ok()?;
    Some(
        (0..nix::sched::CpuSet::count())
            .filter(|&c| set.is_set(c).unwrap_or(false))
            .collect(),
    )
}

/// The CPUs the calling thread may run on (none known if the kernel does not say).
fn allowed_cpus() -> Vec<usize> {
    cpus_of(0).unwrap_or_default()
}

/// Whether the calling thread may run on exactly one CPU (a launch file's `cpu = N`).
fn on_one_cpu() -> bool {
    allowed_cpus().len() == 1
}

/// How a window spent with the idle CPUs polling ended.
enum Outcome {
    /// Asked to stop.
    Stop,
    /// The main input's sample (or one the caller takes as it comes) is in.
    Caught,
    /// Another input woke the stage inside the window.
    Other,
    /// The window ended without a sample.
    Missed,
}

/// The window spent blocked with the idle CPUs polling ([`SpinMode::Idle`]): the request
/// is held from now until the wait ends or the window does, whichever comes first.
/// Returns how long it was held, and how the window ended.
fn idle_window(
    latency: &mut crate::idle::CpuLatency,
    waitset: &Waiter,
    end: Instant,
    ready: impl Fn() -> bool,
) -> (Duration, Result<Outcome, BusError>) {
    let from = Instant::now();
    // A request the kernel refuses to change leaves a plain wait, no worse.
    let _ = latency.hold();
    // epoll rounds the timeout up to the next millisecond: a late sample keeps the
    // request up to a millisecond past the window.
    let woke = wait_timeout(waitset, end.saturating_duration_since(from));
    let _ = latency.release();
    let held = from.elapsed();
    let outcome = woke.map(|woke| {
        if !woke {
            Outcome::Stop
        } else if ready() {
            Outcome::Caught
        } else if Instant::now() < end {
            Outcome::Other
        } else {
            Outcome::Missed
        }
    });
    (held, outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t0: Instant, us: u64) -> Instant {
        t0 + Duration::from_micros(us)
    }

    /// A stage hands its core over only where it is pinned to one CPU, and only when
    /// it spins: where the next stage may run on another CPU, a yield only reorders
    /// this one's queue.
    #[test]
    fn a_stage_hands_its_core_over_only_when_pinned_to_one_cpu_and_spinning() {
        use nix::sched::{CpuSet, sched_setaffinity};
        let allowed = allowed_cpus();
        let first = *allowed.first().expect("a CPU to run on");
        let pinned = std::thread::spawn(move || {
            let mut one = CpuSet::new();
            one.set(first).expect("a CPU");
            sched_setaffinity(nix::unistd::Pid::from_raw(0), &one).expect("pin this thread");
            let spinning = ArrivalSpin::new(600);
            spinning.hand_over();
            (on_one_cpu(), spinning.one_cpu, ArrivalSpin::new(0).one_cpu)
        })
        .join()
        .expect("pinned thread");
        assert_eq!(pinned, (true, true, false));
        if allowed.len() > 1 {
            assert!(!on_one_cpu());
            assert!(!ArrivalSpin::new(600).one_cpu);
        }
    }

    /// `cpus_of` reads what the kernel says in `/proc/<pid>/status` (the outside check),
    /// for this process, and knows nothing of a process that does not exist.
    #[test]
    fn the_cpus_of_a_process_are_the_kernels_allowed_list() {
        let status = std::fs::read_to_string("/proc/self/status").expect("status");
        let listed = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .expect("Cpus_allowed_list")
            .trim()
            .to_owned();
        // The list's ranges ("0-1,4") spelled out.
        let mut want = Vec::new();
        for part in listed.split(',') {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            let (a, b): (usize, usize) = (a.parse().expect("cpu"), b.parse().expect("cpu"));
            want.extend(a..=b);
        }
        assert_eq!(cpus_of(std::process::id()), Some(want));
        // Pid i32::MAX is beyond the kernel's pid_max (at most 2^22); u32::MAX is no pid.
        assert_eq!(cpus_of(i32::MAX as u32), None);
        assert_eq!(cpus_of(u32::MAX), None);
    }

    #[test]
    fn the_period_is_the_median_interval_and_ignores_pauses() {
        let mut s = ArrivalSpin::new(200);
        let t0 = Instant::now();
        assert_eq!(s.period(), None);
        // 33 ms frames, one late by 5 ms, one pause of 3 s.
        let mut t = 0;
        for gap in [33_000, 33_000, 38_000, 33_000, 3_000_000, 33_000, 28_000] {
            t += gap;
            s.arrived(at(t0, t));
        }
        assert_eq!(s.period(), Some(Duration::from_micros(33_000)));
        assert_eq!(s.expected(), Some(at(t0, t + 33_000)));
    }

    #[test]
    fn the_window_is_centred_and_at_most_a_quarter_of_the_period() {
        let t0 = Instant::now();
        let mut wide = ArrivalSpin::new(MAX_SPIN_US);
        let mut none = ArrivalSpin::new(0);
        for k in 0..6 {
            wide.arrived(at(t0, 1_000 * k));
            none.arrived(at(t0, 1_000 * k));
        }
        // 1 ms period: ±125 µs however wide the flag asked.
        let (a, b) = wide.window().unwrap_or((t0, t0));
        assert_eq!((a, b), (at(t0, 5_875), at(t0, 6_125)));
        assert_eq!(none.window(), None);
    }
}
