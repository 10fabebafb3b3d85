//! `vg topic inject`: malformed samples on a live deployment's topics, to show that
//! every subscriber survives them (docs/architecture.md, "Hostile samples").
//!
//! The injector first listens to each topic for a moment to learn its rate and its
//! current sequence number, then publishes garbage on it at `factor` times that rate
//! (at least `factor` Hz, for topics that were quiet), in three kinds, taken in turn:
//! - `noise`: every byte random;
//! - `version`: every byte random but the header's format version, which is ours, so the
//!   sample gets past the version check to the field checks;
//! - `payload`: a well-formed header (our version, no hops, a sequence number within
//!   100 of the topic's live one) over a random payload, so that only the payload's
//!   checks stand between it and the stage.
//!
//! It also sends garbage requests on `sim/control`. The report says how many samples of
//! each kind went out per topic and how many of them would pass [`Message::check`] —
//! a sample that passes is indistinguishable from a real one (a random but possible
//! wheel speed), and only the sequence-number checks downstream can refuse it.

use std::time::{Duration, Instant};

use anyhow::Result;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_interfaces::messages::{AnyBits, Message, SimControlRequest};
use vg_interfaces::topics::{self, Topic};
use vg_interfaces::{HEADER_VERSION, with_topic};
use vg_node::bus::{Bus, ControlClient, Publisher, Subscriber};

use crate::error::input;

/// What `vg topic inject` is asked to do.
#[derive(Debug, Clone)]
pub struct InjectOptions {
    /// Topics to garble (empty: every topic of the table).
    pub topics: Vec<String>,
    /// Seconds to inject for.
    pub seconds: f64,
    /// Garbage rate as a multiple of each topic's measured rate.
    pub factor: f64,
    /// Seconds to listen first, to learn each topic's rate.
    pub measure_s: f64,
    /// Seed of the garbage.
    pub seed: u64,
    /// Also send garbage requests on `sim/control` (at `factor` Hz).
    pub control: bool,
}

/// One topic's share of the garbage.
#[derive(Debug, Clone, Serialize)]
pub struct TopicGarbage {
    /// The topic.
    pub topic: String,
    /// Its rate while the injector listened, Hz (its own samples not counted).
    pub rate_hz: f64,
    /// Samples sent, all kinds.
    pub sent: u64,
    /// Of them every byte random.
    pub noise: u64,
    /// Of them random but for the format version.
    pub version: u64,
    /// Of them a well-formed header over a random payload.
    pub payload: u64,
    /// Of the samples sent, those that pass [`Message::check`] — real-looking garbage.
    pub pass_check: u64,
}

/// What `vg topic inject` did (`--json`).
#[derive(Debug, Clone, Serialize)]
pub struct InjectReport {
    /// Seconds spent injecting.
    pub seconds: f64,
    /// The rate multiple asked for.
    pub factor: f64,
    /// Samples sent on all topics.
    pub sent: u64,
    /// Per topic.
    pub topics: Vec<TopicGarbage>,
    /// Garbage requests sent on `sim/control`.
    pub control_requests: u64,
    /// Of them, answered (an unanswered one timed out after 100 ms).
    pub control_answered: u64,
}

/// Random bytes to copy garbage from: filling a 300 KB frame from a generator each
/// time would cost more than the loop it is meant to disturb.
struct Pool {
    bytes: Vec<u8>,
}

impl Pool {
    const LEN: usize = 1 << 20;

    fn new(rng: &mut ChaCha8Rng) -> Pool {
        let mut bytes = vec![0; Pool::LEN];
        rng.fill_bytes(&mut bytes);
        Pool { bytes }
    }

    /// Fills `out` with random bytes: a random window of the pool, then fresh bytes over
    /// the first few hundred (the header and small payloads differ every time).
    fn fill(&self, rng: &mut ChaCha8Rng, out: &mut [u8]) {
        let n = out.len().min(Pool::LEN);
        let start = rng.random_range(0..=Pool::LEN - n);
        out[..n].copy_from_slice(&self.bytes[start..start + n]);
        let fresh = out.len().min(512);
        rng.fill_bytes(&mut out[..fresh]);
    }
}

/// The three kinds of garbage.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Noise,
    Version,
    Payload,
}

/// Byte offsets in the common header.
const SEQ_AT: usize = 0;
const HOP_COUNT_AT: usize = 16;
const VERSION_AT: usize = 20;

/// One topic's publisher of garbage and its subscriber for the live rate and sequence.
trait Garbler {
    /// Takes what arrived on the topic; returns how many (valid) samples.
    fn watch(&mut self) -> Result<u64>;
    fn send(&mut self, kind: Kind, pool: &Pool, rng: &mut ChaCha8Rng) -> Result<()>;
    fn report(&self, rate_hz: f64) -> TopicGarbage;
}

struct Topical<T: AnyBits> {
    name: &'static str,
    publisher: Publisher<T>,
    subscriber: Subscriber<T>,
    live_seq: u64,
    sent: [u64; 3],
    pass_check: u64,
}

impl<T: AnyBits> Garbler for Topical<T> {
    fn watch(&mut self) -> Result<u64> {
        let mut n = 0;
        while let Some(s) = self.subscriber.receive()? {
            self.live_seq = self.live_seq.max(Message::header(s.payload()).seq);
            n += 1;
        }
        Ok(n)
    }

    fn send(&mut self, kind: Kind, pool: &Pool, rng: &mut ChaCha8Rng) -> Result<()> {
        let live = self.live_seq;
        let mut passed = false;
        self.publisher.send_bytes(|b| {
            pool.fill(rng, b);
            if matches!(kind, Kind::Version | Kind::Payload) {
                b[VERSION_AT..VERSION_AT + 4].copy_from_slice(&HEADER_VERSION.to_ne_bytes());
            }
            if matches!(kind, Kind::Payload) {
                let seq = live.saturating_add_signed(rng.random_range(-100..=100));
                b[SEQ_AT..SEQ_AT + 8].copy_from_slice(&seq.to_ne_bytes());
                b[HOP_COUNT_AT..HOP_COUNT_AT + 4].copy_from_slice(&0u32.to_ne_bytes());
            }
            passed = T::view(b).is_some_and(|m| m.check().is_ok());
        })?;
        self.sent[kind as usize] += 1;
        self.pass_check += u64::from(passed);
        Ok(())
    }

    fn report(&self, rate_hz: f64) -> TopicGarbage {
        TopicGarbage {
            topic: self.name.to_owned(),
            rate_hz,
            sent: self.sent.iter().sum(),
            noise: self.sent[Kind::Noise as usize],
            version: self.sent[Kind::Version as usize],
            payload: self.sent[Kind::Payload as usize],
            pass_check: self.pass_check,
        }
    }
}

fn garbler<T: AnyBits>(bus: &Bus, topic: &Topic<T>) -> Result<Box<dyn Garbler>> {
    Ok(Box::new(Topical {
        name: topic.name,
        publisher: bus.publisher(topic)?,
        subscriber: bus.subscriber(topic)?,
        live_seq: 0,
        sent: [0; 3],
        pass_check: 0,
    }))
}

/// Garbage requests on `sim/control`: random command, padding and pose.
fn garbage_request(rng: &mut ChaCha8Rng) -> SimControlRequest {
    SimControlRequest {
        command: rng.next_u32(),
        reserved: rng.next_u32(),
        x_m: f64::from_bits(rng.next_u64()),
        y_m: f64::from_bits(rng.next_u64()),
        heading_rad: f64::from_bits(rng.next_u64()),
    }
}

/// Runs the injector against the deployment `prefix`.
pub fn inject(prefix: &str, o: &InjectOptions, progress: &dyn Fn(&str)) -> Result<InjectReport> {
    for (flag, v) in [
        ("--seconds", o.seconds),
        ("--factor", o.factor),
        ("--measure", o.measure_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(input(format!("{flag} must be a positive number")));
        }
    }
    let names: Vec<String> = if o.topics.is_empty() {
        topics::topic_names().map(str::to_owned).collect()
    } else {
        o.topics.clone()
    };
    let bus = Bus::open(prefix, "vg-inject")?;
    let mut garblers = Vec::new();
    for name in &names {
        garblers.push(with_topic!(
            name.as_str(),
            |t| garbler(&bus, t),
            Err(crate::topic_cmd::unknown_topic(name))
        )?);
    }
    let control: Option<ControlClient> = if o.control {
        Some(bus.control_client()?)
    } else {
        None
    };

    // Learn each topic's rate and live sequence number.
    let listen = Instant::now();
    let mut seen = vec![0u64; garblers.len()];
    while listen.elapsed().as_secs_f64() < o.measure_s {
        for (g, n) in garblers.iter_mut().zip(&mut seen) {
            *n += g.watch()?;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let listened = listen.elapsed().as_secs_f64();
    let rates: Vec<f64> = seen.iter().map(|&n| n as f64 / listened).collect();
    let periods: Vec<Duration> = rates
        .iter()
        .map(|&r| Duration::from_secs_f64(1.0 / (o.factor * r.max(1.0))))
        .collect();
    progress(&format!(
        "injecting malformed samples on {} topics at {}× their rates for {} s",
        garblers.len(),
        o.factor,
        o.seconds
    ));

    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let pool = Pool::new(&mut rng);
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(o.seconds);
    let mut next: Vec<Instant> = vec![start; garblers.len()];
    let control_period = Duration::from_secs_f64(1.0 / o.factor);
    let mut next_control = start;
    let (mut control_requests, mut control_answered) = (0u64, 0u64);
    let kinds = [Kind::Noise, Kind::Version, Kind::Payload];
    let mut turn = 0usize;
    loop {
        let now = Instant::now();
        if now >= end || vg_node::bus::sleep_or_stop(bus.node(), Duration::ZERO) {
            break;
        }
        for (i, g) in garblers.iter_mut().enumerate() {
            g.watch()?;
            // Catch up at most ten periods behind (the sleeps overshoot), so that the
            // rate asked for is the rate sent, but a stalled injector does not burst.
            while next[i] <= now {
                g.send(kinds[turn % 3], &pool, &mut rng)?;
                turn += 1;
                let floor = now.checked_sub(10 * periods[i]).unwrap_or(now);
                next[i] = (next[i] + periods[i]).max(floor);
            }
        }
        if let Some(c) = &control
            && next_control <= now
        {
            control_requests += 1;
            if c.request(garbage_request(&mut rng), Duration::from_millis(100))
                .is_ok()
            {
                control_answered += 1;
            }
            next_control = now + control_period;
        }
        let soonest = next
            .iter()
            .copied()
            .chain(control.as_ref().map(|_| next_control))
            .min()
            .unwrap_or(end)
            .min(end);
        std::thread::sleep(soonest.saturating_duration_since(Instant::now()));
    }
    let topics: Vec<TopicGarbage> = garblers
        .iter()
        .zip(&rates)
        .map(|(g, &r)| g.report(r))
        .collect();
    Ok(InjectReport {
        seconds: start.elapsed().as_secs_f64(),
        factor: o.factor,
        sent: topics.iter().map(|t| t.sent).sum(),
        topics,
        control_requests,
        control_answered,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Garbage of the `payload` kind has a header the subscriber takes: only the
    /// payload's checks refuse it. Seen through the real bus.
    #[test]
    fn every_kind_of_garbage_is_refused_by_a_subscriber_and_counted() {
        let prefix = format!("vg-test-inject-{}", std::process::id());
        let bus = Bus::open(&prefix, "unit").expect("bus");
        let real = bus.publisher(&topics::ROBOT_SENSORS).expect("publisher");
        let sub = bus.subscriber(&topics::ROBOT_SENSORS).expect("subscriber");
        let mut g = Topical {
            name: topics::ROBOT_SENSORS.name,
            publisher: bus.publisher(&topics::ROBOT_SENSORS).expect("publisher"),
            subscriber: bus.subscriber(&topics::ROBOT_SENSORS).expect("subscriber"),
            live_seq: 40,
            sent: [0; 3],
            pass_check: 0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pool = Pool::new(&mut rng);
        // Fewer than the subscriber buffers (8), so that every one is judged.
        for i in 0..6 {
            g.send(
                [Kind::Noise, Kind::Version, Kind::Payload][i % 3],
                &pool,
                &mut rng,
            )
            .expect("send");
        }
        real.send(vg_interfaces::messages::SensorReading::at_rest(
            vg_interfaces::Header::new(41, 0),
        ))
        .expect("send");
        let mut taken = Vec::new();
        while let Some(s) = sub
            .receive_timeout(Duration::from_millis(200))
            .expect("receive")
        {
            taken.push(s.header.seq);
        }
        assert_eq!(taken, vec![41], "only the real sample gets through");
        assert_eq!(g.pass_check, 0);
        assert_eq!(g.sent, [2, 2, 2]);
        assert_eq!((sub.foreign(), sub.malformed()), (2, 4));
    }
}
