//! The Khepera serial protocol: ASCII commands of one upper-case letter and
//! comma-separated integers, ended by a line feed; replies of the command's lower-case
//! letter and its values, ended by CR/LF. Encoding and parsing are pure functions of
//! bytes, so that nothing the robot (or line noise) says can do more than return an
//! error.

/// Longest reply line accepted, bytes (the longest real one, `n` with eight values, is
/// under 50).
pub const MAX_LINE: usize = 96;

/// A command to the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// `D,l,r`: set the wheel speeds, speed units.
    SetSpeed(i32, i32),
    /// `E`: read the wheel speeds.
    ReadSpeed,
    /// `G,l,r`: set the position counters, pulses.
    SetPosition(i64, i64),
    /// `H`: read the position counters.
    ReadPosition,
    /// `N`: read the eight IR proximity sensors.
    ReadProximity,
}

impl Command {
    /// The command's letter.
    pub fn letter(&self) -> u8 {
        match self {
            Command::SetSpeed(..) => b'D',
            Command::ReadSpeed => b'E',
            Command::SetPosition(..) => b'G',
            Command::ReadPosition => b'H',
            Command::ReadProximity => b'N',
        }
    }

    /// The bytes sent.
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Command::SetSpeed(l, r) => format!("D,{l},{r}\n"),
            Command::SetPosition(l, r) => format!("G,{l},{r}\n"),
            Command::ReadSpeed => "E\n".to_owned(),
            Command::ReadPosition => "H\n".to_owned(),
            Command::ReadProximity => "N\n".to_owned(),
        }
        .into_bytes()
    }

    /// Parses a command line as the robot receives it (without its line end).
    pub fn parse(line: &[u8]) -> Result<Command, ProtocolError> {
        let text = std::str::from_utf8(line).map_err(|_| ProtocolError::NotAscii)?;
        let text = text.trim_end_matches(['\r', '\n']);
        let mut parts = text.split(',');
        let head = parts.next().unwrap_or("");
        let values: Vec<&str> = parts.collect();
        let ints = |n: usize| -> Result<Vec<i64>, ProtocolError> {
            if values.len() != n {
                return Err(ProtocolError::Fields {
                    letter: head.bytes().next().unwrap_or(b'?'),
                    expected: n,
                    found: values.len(),
                });
            }
            values.iter().map(|v| number(v)).collect()
        };
        let speed = |v: i64| i32::try_from(v).map_err(|_| ProtocolError::Range(v));
        match head {
            "D" => {
                let v = ints(2)?;
                Ok(Command::SetSpeed(speed(v[0])?, speed(v[1])?))
            }
            "E" => ints(0).map(|_| Command::ReadSpeed),
            "G" => {
                let v = ints(2)?;
                Ok(Command::SetPosition(v[0], v[1]))
            }
            "H" => ints(0).map(|_| Command::ReadPosition),
            "N" => ints(0).map(|_| Command::ReadProximity),
            _ => Err(ProtocolError::UnknownCommand(
                text.chars().take(16).collect(),
            )),
        }
    }
}

/// A reply from the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// `d`, `g`: done.
    Ack,
    /// `e,l,r`: wheel speeds, speed units.
    Speeds(i32, i32),
    /// `h,l,r`: position counters, pulses.
    Positions(i64, i64),
    /// `n,v0,…,v7`: IR proximity, 0…1023.
    Proximity([u16; 8]),
}

impl Reply {
    /// The bytes the robot sends for this reply to `command`.
    pub fn encode(&self, command: &Command) -> Vec<u8> {
        let letter = command.letter().to_ascii_lowercase() as char;
        match self {
            Reply::Ack => format!("{letter}\r\n"),
            Reply::Speeds(l, r) => format!("{letter},{l},{r}\r\n"),
            Reply::Positions(l, r) => format!("{letter},{l},{r}\r\n"),
            Reply::Proximity(v) => {
                let v: Vec<String> = v.iter().map(u16::to_string).collect();
                format!("{letter},{}\r\n", v.join(","))
            }
        }
        .into_bytes()
    }
}

/// What is wrong with a line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// Bytes outside printable ASCII.
    #[error("bytes that are not ASCII text")]
    NotAscii,
    /// The reply is to another command.
    #[error("a reply {found:?} to command {expected:?}")]
    WrongLetter {
        /// The letter expected.
        expected: char,
        /// The reply's first characters.
        found: String,
    },
    /// The wrong number of values.
    #[error("{expected} values expected after '{}', {found} found", *letter as char)]
    Fields {
        /// The line's letter.
        letter: u8,
        /// Values expected.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A value is not a number.
    #[error("{0:?} is not a number")]
    NotANumber(String),
    /// A value is out of range.
    #[error("value {0} out of range")]
    Range(i64),
    /// A command the robot does not know.
    #[error("unknown command {0:?}")]
    UnknownCommand(String),
    /// A line longer than any reply.
    #[error("a line of more than {MAX_LINE} bytes")]
    TooLong,
}

fn number(v: &str) -> Result<i64, ProtocolError> {
    let t = v.trim();
    t.parse::<i64>()
        .map_err(|_| ProtocolError::NotANumber(t.chars().take(16).collect()))
}

/// Parses the reply `line` (without its line end) to `command`.
pub fn parse_reply(command: &Command, line: &[u8]) -> Result<Reply, ProtocolError> {
    if line.len() > MAX_LINE {
        return Err(ProtocolError::TooLong);
    }
    if !line.iter().all(|b| b.is_ascii_graphic() || *b == b' ') {
        return Err(ProtocolError::NotAscii);
    }
    // Checked just above: printable ASCII is UTF-8.
    let text = std::str::from_utf8(line).map_err(|_| ProtocolError::NotAscii)?;
    let expected = command.letter().to_ascii_lowercase() as char;
    let mut parts = text.split(',');
    let head = parts.next().unwrap_or("");
    if head.len() != 1 || !head.starts_with(expected) {
        return Err(ProtocolError::WrongLetter {
            expected,
            found: text.chars().take(16).collect(),
        });
    }
    let values: Vec<&str> = parts.collect();
    let want = |n: usize| -> Result<Vec<i64>, ProtocolError> {
        if values.len() != n {
            return Err(ProtocolError::Fields {
                letter: expected as u8,
                expected: n,
                found: values.len(),
            });
        }
        values.iter().map(|v| number(v)).collect()
    };
    match command {
        Command::SetSpeed(..) | Command::SetPosition(..) => want(0).map(|_| Reply::Ack),
        Command::ReadSpeed => {
            let v = want(2)?;
            let s = |x: i64| i32::try_from(x).map_err(|_| ProtocolError::Range(x));
            Ok(Reply::Speeds(s(v[0])?, s(v[1])?))
        }
        Command::ReadPosition => {
            let v = want(2)?;
            Ok(Reply::Positions(v[0], v[1]))
        }
        Command::ReadProximity => {
            let v = want(8)?;
            let mut out = [0u16; 8];
            for (o, x) in out.iter_mut().zip(v) {
                *o = u16::try_from(x)
                    .ok()
                    .filter(|&x| x <= 1023)
                    .ok_or(ProtocolError::Range(x))?;
            }
            Ok(Reply::Proximity(out))
        }
    }
}

/// Splits a byte stream into lines ended by LF (a CR before it is dropped). A line that
/// grows past [`MAX_LINE`] is thrown away up to its end and reported once.
#[derive(Debug, Clone, Default)]
pub struct LineReader {
    buf: Vec<u8>,
    overflow: bool,
}

/// One item out of a [`LineReader`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// A whole line, without its end.
    Text(Vec<u8>),
    /// A line that was too long (its bytes are gone).
    TooLong,
}

impl LineReader {
    /// An empty reader.
    pub fn new() -> LineReader {
        LineReader::default()
    }

    /// Forgets a partial line (after a timeout or a reconnect).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.overflow = false;
    }

    /// Feeds `bytes`; returns the lines they complete.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<Line> {
        let mut out = Vec::new();
        for &b in bytes {
            if b == b'\n' {
                if self.overflow {
                    out.push(Line::TooLong);
                } else {
                    if self.buf.last() == Some(&b'\r') {
                        self.buf.pop();
                    }
                    out.push(Line::Text(std::mem::take(&mut self.buf)));
                }
                self.buf.clear();
                self.overflow = false;
            } else if self.overflow {
                continue;
            } else if self.buf.len() >= MAX_LINE {
                self.overflow = true;
                self.buf.clear();
            } else {
                self.buf.push(b);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn commands_and_replies_are_the_khepera_bytes() {
        assert_eq!(Command::SetSpeed(5, -3).encode(), b"D,5,-3\n");
        assert_eq!(Command::ReadProximity.encode(), b"N\n");
        assert_eq!(Command::parse(b"D,5,-3"), Ok(Command::SetSpeed(5, -3)));
        assert_eq!(Command::parse(b"H\r"), Ok(Command::ReadPosition));
        let n = Reply::Proximity([1, 2, 3, 4, 5, 6, 7, 1023]);
        assert_eq!(
            n.encode(&Command::ReadProximity),
            b"n,1,2,3,4,5,6,7,1023\r\n"
        );
        assert_eq!(
            parse_reply(&Command::ReadProximity, b"n,1,2,3,4,5,6,7,1023"),
            Ok(n)
        );
        assert_eq!(
            parse_reply(&Command::ReadPosition, b"h,-120,340"),
            Ok(Reply::Positions(-120, 340))
        );
        assert_eq!(parse_reply(&Command::SetSpeed(1, 1), b"d"), Ok(Reply::Ack));
    }

    #[test]
    fn wrong_replies_are_named() {
        let n = Command::ReadProximity;
        assert!(matches!(
            parse_reply(&n, b"h,1,2"),
            Err(ProtocolError::WrongLetter { .. })
        ));
        assert!(matches!(
            parse_reply(&n, b"n,1,2,3"),
            Err(ProtocolError::Fields { found: 3, .. })
        ));
        assert!(matches!(
            parse_reply(&n, b"n,1,2,3,4,5,6,7,2000"),
            Err(ProtocolError::Range(2000))
        ));
        assert!(matches!(
            parse_reply(&n, b"n,1,2,x,4,5,6,7,8"),
            Err(ProtocolError::NotANumber(_))
        ));
        assert_eq!(parse_reply(&n, b"n,\xff"), Err(ProtocolError::NotAscii));
        assert!(matches!(
            Command::parse(b"Z,1"),
            Err(ProtocolError::UnknownCommand(_))
        ));
    }

    #[test]
    fn lines_split_on_line_feeds_and_overlong_ones_are_dropped() {
        let mut r = LineReader::new();
        assert_eq!(r.feed(b"d\r\nh,1"), vec![Line::Text(b"d".to_vec())]);
        assert_eq!(r.feed(b",2\r\n"), vec![Line::Text(b"h,1,2".to_vec())]);
        let long = vec![b'x'; MAX_LINE + 10];
        assert!(r.feed(&long).is_empty());
        assert_eq!(
            r.feed(b"\nd\n"),
            vec![Line::TooLong, Line::Text(b"d".to_vec())]
        );
    }

    proptest! {
        /// Random bytes as replies: parsing never panics, whatever the command.
        #[test]
        fn random_replies_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let mut r = LineReader::new();
            for line in r.feed(&bytes) {
                if let Line::Text(t) = line {
                    for c in [
                        Command::SetSpeed(1, 2),
                        Command::ReadSpeed,
                        Command::SetPosition(0, 0),
                        Command::ReadPosition,
                        Command::ReadProximity,
                    ] {
                        let _ = parse_reply(&c, &t);
                    }
                    let _ = Command::parse(&t);
                }
            }
        }

        /// Every reply the emulator can encode parses back to itself.
        #[test]
        fn replies_round_trip(v in proptest::array::uniform8(0u16..=1023), l in any::<i32>(), r in any::<i32>()) {
            let c = Command::ReadProximity;
            let bytes = Reply::Proximity(v).encode(&c);
            let mut reader = LineReader::new();
            let lines = reader.feed(&bytes);
            prop_assert_eq!(lines.len(), 1);
            if let Line::Text(t) = &lines[0] {
                prop_assert_eq!(parse_reply(&c, t), Ok(Reply::Proximity(v)));
            }
            let c = Command::ReadSpeed;
            let bytes = Reply::Speeds(l, r).encode(&c);
            let lines = reader.feed(&bytes);
            if let Line::Text(t) = &lines[0] {
                prop_assert_eq!(parse_reply(&c, t), Ok(Reply::Speeds(l, r)));
            }
        }
    }
}
