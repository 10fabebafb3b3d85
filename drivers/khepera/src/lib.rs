//! The Khepera: its serial protocol, the units it counts in, a serial link with
//! timeouts and retries, and the conversion from its readings to `robot/sensors`. The
//! `vg-driver-khepera` process moves samples between the bus and a [`Link`]; the
//! `vg-khepera-emu` process plays the robot on a pseudo-terminal, backed by the
//! simulator.
//!
//! ```
//! use vg_driver_khepera::protocol::{Command, Reply, parse_reply};
//!
//! let ask = Command::ReadPosition;
//! assert_eq!(ask.encode(), b"H\n");
//! // The robot's answer, without its line end; line noise is an error, never a panic.
//! assert_eq!(parse_reply(&ask, b"h,120,-40")?, Reply::Positions(120, -40));
//! assert!(parse_reply(&ask, b"h,12x,4").is_err());
//! # Ok::<(), vg_driver_khepera::protocol::ProtocolError>(())
//! ```

#![warn(missing_docs)]

pub mod protocol;

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use protocol::{Command, Line, LineReader, ProtocolError, Reply, parse_reply};
use vg_interfaces::messages::{IR_BEARINGS_DEG, IR_SENSORS};

/// What the robot counts in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    /// Wheel travel per position-counter pulse, mm.
    pub mm_per_pulse: f64,
    /// Wheel speed per speed unit of `D` and `E`, m/s.
    pub speed_unit_mps: f64,
    /// Largest speed command, units.
    pub max_speed_units: i32,
}

/// The period a speed command counts pulses in: both models take speeds in pulses per
/// 10 ms.
pub const SPEED_PERIOD_S: f64 = 0.010;

impl Units {
    /// A robot of `mm_per_pulse`, its speed unit one pulse per [`SPEED_PERIOD_S`].
    pub const fn of_pulse(mm_per_pulse: f64) -> Units {
        Units {
            mm_per_pulse,
            speed_unit_mps: mm_per_pulse / 1000.0 / SPEED_PERIOD_S,
            max_speed_units: 127,
        }
    }

    /// The Khepera I: 0.08 mm per pulse, so a speed unit is 8 mm/s.
    pub const KHEPERA_I: Units = Units::of_pulse(0.08);
    /// The Khepera II: 1/12 mm per pulse, so a speed unit is 1/120 m/s (8.3 mm/s).
    pub const KHEPERA_II: Units = Units::of_pulse(1.0 / 12.0);

    /// The speed command for `mps`, rounded and clamped.
    pub fn speed_units(&self, mps: f64) -> i32 {
        if !mps.is_finite() {
            return 0;
        }
        let u = (mps / self.speed_unit_mps).round();
        u.clamp(
            -f64::from(self.max_speed_units),
            f64::from(self.max_speed_units),
        ) as i32
    }

    /// The wheel speed of `units`, m/s.
    pub fn mps(&self, units: i32) -> f64 {
        f64::from(units) * self.speed_unit_mps
    }

    /// Metres of `pulses`.
    pub fn metres(&self, pulses: i64) -> f64 {
        pulses as f64 * self.mm_per_pulse / 1000.0
    }

    /// Pulses of `metres` (rounded).
    pub fn pulses(&self, metres: f64) -> i64 {
        (metres * 1000.0 / self.mm_per_pulse).round() as i64
    }
}

/// Why a transaction with the robot failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// No reply in time, after every retry.
    #[error("no reply to {command} within {timeout_ms} ms ({tries} tries)")]
    Timeout {
        /// The command, as sent.
        command: String,
        /// Per try.
        timeout_ms: u64,
        /// Tries made.
        tries: u32,
    },
    /// Replies came but none made sense.
    #[error("garbled reply to {command}: {error}")]
    Garbled {
        /// The command, as sent.
        command: String,
        /// The last reply's fault.
        error: ProtocolError,
    },
    /// The port itself failed (unplugged, closed).
    #[error("the serial port failed: {0}")]
    Io(#[from] std::io::Error),
}

/// A serial link to the robot: one command, one reply, with a timeout per try and
/// retries; stale or garbled lines are skipped.
pub struct Link<P: Read + Write> {
    port: P,
    reader: LineReader,
    timeout: Duration,
    retries: u32,
}

impl<P: Read + Write> Link<P> {
    /// A link over `port` (whose own read timeout should be short, a few ms).
    pub fn new(port: P, timeout: Duration, retries: u32) -> Link<P> {
        Link {
            port,
            reader: LineReader::new(),
            timeout,
            retries,
        }
    }

    /// Sends `command` and returns its reply.
    pub fn transact(&mut self, command: Command) -> Result<Reply, LinkError> {
        let bytes = command.encode();
        let shown = String::from_utf8_lossy(&bytes).trim().to_owned();
        let mut last_garble = None;
        let tries = self.retries + 1;
        for _ in 0..tries {
            self.reader.clear();
            self.port.write_all(&bytes)?;
            self.port.flush()?;
            let deadline = Instant::now() + self.timeout;
            let mut buf = [0u8; 128];
            // A garbled reply is retried at once; a reply to another command (one that
            // came after its timeout) is skipped and the wait goes on.
            let mut garbled = false;
            while Instant::now() < deadline && !garbled {
                let n = match self.port.read(&mut buf) {
                    Ok(0) => {
                        return Err(LinkError::Io(std::io::Error::new(
                            ErrorKind::UnexpectedEof,
                            "the port was closed",
                        )));
                    }
                    Ok(n) => n,
                    Err(e)
                        if matches!(
                            e.kind(),
                            ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                        ) =>
                    {
                        continue;
                    }
                    Err(e) => return Err(LinkError::Io(e)),
                };
                for line in self.reader.feed(&buf[..n]) {
                    let text = match line {
                        Line::Text(t) => t,
                        Line::TooLong => {
                            last_garble = Some(ProtocolError::TooLong);
                            garbled = true;
                            continue;
                        }
                    };
                    match parse_reply(&command, &text) {
                        Ok(r) => return Ok(r),
                        Err(ProtocolError::WrongLetter { .. }) => {}
                        Err(e) => {
                            last_garble = Some(e);
                            garbled = true;
                        }
                    }
                }
            }
        }
        Err(match last_garble {
            Some(error) => LinkError::Garbled {
                command: shown,
                error,
            },
            None => LinkError::Timeout {
                command: shown,
                timeout_ms: self.timeout.as_millis() as u64,
                tries,
            },
        })
    }

    /// Sets the wheel speeds, m/s.
    pub fn set_speed(
        &mut self,
        units: &Units,
        left_mps: f64,
        right_mps: f64,
    ) -> Result<(), LinkError> {
        self.transact(Command::SetSpeed(
            units.speed_units(left_mps),
            units.speed_units(right_mps),
        ))
        .map(|_| ())
    }

    /// Reads the position counters and the IR sensors.
    pub fn read_sensors(&mut self) -> Result<Readings, LinkError> {
        let counters = match self.transact(Command::ReadPosition)? {
            Reply::Positions(l, r) => (l, r),
            other => return Err(unexpected(Command::ReadPosition, other)),
        };
        let ir = match self.transact(Command::ReadProximity)? {
            Reply::Proximity(v) => v,
            other => return Err(unexpected(Command::ReadProximity, other)),
        };
        Ok(Readings { counters, ir })
    }
}

fn unexpected(command: Command, reply: Reply) -> LinkError {
    LinkError::Garbled {
        command: String::from_utf8_lossy(&command.encode()).trim().to_owned(),
        error: ProtocolError::WrongLetter {
            expected: command.letter().to_ascii_lowercase() as char,
            found: format!("{reply:?}"),
        },
    }
}

/// One frame's readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Readings {
    /// Position counters (left, right), pulses.
    pub counters: (i64, i64),
    /// IR proximity.
    pub ir: [u16; IR_SENSORS],
}

/// The bumper sector (of 8, counter-clockwise from the front) each IR sensor faces.
pub fn ir_sector(sensor: usize) -> u8 {
    let b = IR_BEARINGS_DEG[sensor % IR_SENSORS];
    ((b / 45.0).round() as i64).rem_euclid(8) as u8
}

/// Bumper bits from IR: a sector is "touching" when a sensor facing it reads at least
/// `threshold` (the Khepera has no bumpers; its IR saturates on contact).
pub fn bumpers_from_ir(ir: &[u16; IR_SENSORS], threshold: u16) -> u8 {
    ir.iter()
        .enumerate()
        .filter(|(_, v)| **v >= threshold)
        .fold(0u8, |bits, (i, _)| bits | (1 << ir_sector(i)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_round_trip_and_clamp() {
        let u = Units::KHEPERA_I;
        assert_eq!(u.speed_units(0.05), 6);
        assert_eq!(u.speed_units(-0.05), -6);
        assert_eq!(u.speed_units(10.0), 127);
        assert_eq!(u.speed_units(f64::NAN), 0);
        assert_eq!(u.pulses(0.1), 1250);
        assert!((u.metres(1250) - 0.1).abs() < 1e-12);
        // A speed unit is one pulse per 10 ms: 8 mm/s and 1/120 m/s.
        assert!((Units::KHEPERA_I.speed_unit_mps - 0.008).abs() < 1e-15);
        assert!((Units::KHEPERA_II.speed_unit_mps - 1.0 / 120.0).abs() < 1e-15);
        assert_eq!(Units::KHEPERA_II.speed_units(0.05), 6);
    }

    #[test]
    fn ir_faces_the_sectors_it_sees() {
        let sectors: Vec<u8> = (0..8).map(ir_sector).collect();
        assert_eq!(sectors, [2, 1, 0, 0, 7, 6, 4, 4]);
        let mut ir = [0u16; 8];
        ir[2] = 1000;
        ir[6] = 950;
        assert_eq!(bumpers_from_ir(&ir, 900), 0b0001_0001);
        assert_eq!(bumpers_from_ir(&ir, 1001), 0);
    }

    /// A port that answers from a script.
    struct Script {
        replies: std::collections::VecDeque<Vec<u8>>,
        pending: Vec<u8>,
        sent: Vec<u8>,
    }

    impl Read for Script {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            if self.pending.is_empty() {
                return Err(std::io::Error::new(ErrorKind::TimedOut, "nothing"));
            }
            let n = buf.len().min(self.pending.len());
            buf[..n].copy_from_slice(&self.pending[..n]);
            self.pending.drain(..n);
            Ok(n)
        }
    }

    impl Write for Script {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.sent.extend_from_slice(b);
            if let Some(r) = self.replies.pop_front() {
                self.pending.extend(r);
            }
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn link(replies: &[&[u8]]) -> Link<Script> {
        Link::new(
            Script {
                replies: replies.iter().map(|r| r.to_vec()).collect(),
                pending: Vec::new(),
                sent: Vec::new(),
            },
            Duration::from_millis(5),
            2,
        )
    }

    #[test]
    fn a_garbled_reply_is_retried() {
        let mut l = link(&[b"h,1,\x07\r\n", b"h,12,34\r\n"]);
        assert_eq!(
            l.transact(Command::ReadPosition).expect("retried"),
            Reply::Positions(12, 34)
        );
        assert_eq!(l.port.sent, b"H\nH\n");
    }

    #[test]
    fn a_stale_reply_is_skipped() {
        let mut l = link(&[b"d\r\nn,1,2,3,4,5,6,7,8\r\n"]);
        assert_eq!(
            l.transact(Command::ReadProximity).expect("the n line"),
            Reply::Proximity([1, 2, 3, 4, 5, 6, 7, 8])
        );
    }

    proptest::proptest! {
        // Each silent try waits out its 5 ms timeout: fewer cases than the default.
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(48))]
        /// Random bytes as the robot's replies: every transaction returns, with a reply
        /// or an error, and never panics.
        #[test]
        fn random_replies_through_the_link_never_panic(
            replies in proptest::collection::vec(proptest::collection::vec(proptest::prelude::any::<u8>(), 0..40), 0..6)
        ) {
            let refs: Vec<&[u8]> = replies.iter().map(Vec::as_slice).collect();
            let mut l = link(&refs);
            let _ = l.read_sensors();
            let _ = l.set_speed(&Units::KHEPERA_I, 0.05, -0.05);
            let _ = l.transact(Command::ReadSpeed);
        }
    }

    #[test]
    fn silence_and_nonsense_are_errors_not_panics() {
        let mut l = link(&[]);
        assert!(matches!(
            l.transact(Command::ReadPosition),
            Err(LinkError::Timeout { tries: 3, .. })
        ));
        let mut l = link(&[b"e,x\r\n", b"e,1\r\n", b"\xff\xfe\r\n"]);
        assert!(matches!(
            l.transact(Command::ReadSpeed),
            Err(LinkError::Garbled { .. })
        ));
    }
}
