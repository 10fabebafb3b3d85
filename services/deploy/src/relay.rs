//! The supervisor's output relay: one thread, for the supervisor's whole life, reads
//! every child's stdout and stderr (`poll(2)` over all of them) and hands each complete
//! line to the log, prefixed by the child's name.
//!
//! One thread rather than one per stream per start: a supervisor that restarts
//! processes all day (`vg chaos`) then starts no threads after its first children, so its
//! resident memory does not grow with restarts (each new thread costs a stack and, in
//! glibc, may claim a malloc arena of its own).

use std::fs::File;
use std::io::Read;
use std::os::fd::{AsFd, OwnedFd};
use std::sync::mpsc;
use std::time::Duration;

use nix::poll::{PollFd, PollFlags, PollTimeout, poll};

/// Where children's prefixed output lines go.
pub type LogSink = std::sync::Arc<dyn Fn(&str) + Send + Sync>;

/// The longest line kept whole; a longer one is handed on in pieces of this size.
const MAX_LINE: usize = 64 * 1024;

/// A stream to relay: the name its lines are prefixed with, the read end of its pipe.
struct Stream {
    name: String,
    file: File,
    partial: Vec<u8>,
}

/// The relay thread's handle (see the module documentation).
pub struct Relay {
    streams: mpsc::Sender<(String, OwnedFd)>,
    wake: OwnedFd,
    done: mpsc::Receiver<()>,
}

impl Relay {
    /// Starts the relay thread, which hands lines to `log`.
    pub fn start(log: LogSink) -> std::io::Result<Relay> {
        let (wake_read, wake) = nix::unistd::pipe().map_err(std::io::Error::from)?;
        let (streams, incoming) = mpsc::channel();
        let (finished, done) = mpsc::channel();
        std::thread::Builder::new()
            .name("vg-launch-relay".into())
            .spawn(move || {
                run(&log, File::from(wake_read), &incoming);
                let _ = finished.send(());
            })?;
        Ok(Relay {
            streams,
            wake,
            done,
        })
    }

    /// Relays the lines read from `fd` as `name`'s, until it ends.
    pub fn add(&self, name: &str, fd: OwnedFd) {
        if self.streams.send((name.to_owned(), fd)).is_ok() {
            self.poke();
        }
    }

    fn poke(&self) {
        let _ = nix::unistd::write(&self.wake, &[1]);
    }
}

impl Drop for Relay {
    /// Lets the thread hand on what the streams still hold, for up to a second (a
    /// stream some grandchild keeps open would otherwise hold the supervisor's exit).
    fn drop(&mut self) {
        let (gone, _) = mpsc::channel();
        drop(std::mem::replace(&mut self.streams, gone));
        self.poke();
        let _ = self.done.recv_timeout(Duration::from_secs(1));
    }
}

/// The relay thread: until the handle is dropped and every stream has ended.
fn run(log: &LogSink, mut wake: File, incoming: &mpsc::Receiver<(String, OwnedFd)>) {
    let mut streams: Vec<Stream> = Vec::new();
    let mut open = true;
    let mut buf = vec![0u8; 16 * 1024];
    while open || !streams.is_empty() {
        let ready: Vec<bool> = {
            let mut fds: Vec<PollFd> = Vec::with_capacity(streams.len() + 1);
            fds.push(PollFd::new(wake.as_fd(), PollFlags::POLLIN));
            fds.extend(
                streams
                    .iter()
                    .map(|s| PollFd::new(s.file.as_fd(), PollFlags::POLLIN)),
            );
            // Without the handle nothing can wake us: look again every 100 ms.
            let timeout = if open {
                PollTimeout::NONE
            } else {
                PollTimeout::from(100u16)
            };
            match poll(&mut fds, timeout) {
                Ok(_) => fds
                    .iter()
                    .map(|f| f.revents().is_some_and(|r| !r.is_empty()))
                    .collect(),
                Err(nix::errno::Errno::EINTR) => continue,
                Err(_) => return,
            }
        };
        if ready[0] {
            let mut drain = [0u8; 64];
            let _ = wake.read(&mut drain);
            loop {
                match incoming.try_recv() {
                    Ok((name, fd)) => streams.push(Stream {
                        name,
                        file: File::from(fd),
                        partial: Vec::new(),
                    }),
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        open = false;
                        break;
                    }
                }
            }
        }
        // The streams polled are the first `ready.len() - 1`; any added above wait for
        // the next round.
        let polled = ready.len() - 1;
        let mut ended = Vec::new();
        for (k, s) in streams.iter_mut().enumerate().take(polled) {
            if !ready[k + 1] {
                continue;
            }
            match s.file.read(&mut buf) {
                Ok(0) | Err(_) => {
                    if !s.partial.is_empty() {
                        line(log, &s.name, &s.partial);
                    }
                    ended.push(k);
                }
                Ok(n) => {
                    s.partial.extend_from_slice(&buf[..n]);
                    let mut from = 0;
                    while let Some(at) = s.partial[from..].iter().position(|&b| b == b'\n') {
                        line(log, &s.name, &s.partial[from..from + at]);
                        from += at + 1;
                    }
                    s.partial.drain(..from);
                    if s.partial.len() >= MAX_LINE {
                        line(log, &s.name, &s.partial);
                        s.partial.clear();
                    }
                }
            }
        }
        for k in ended.into_iter().rev() {
            streams.swap_remove(k);
        }
    }
}

fn line(log: &LogSink, name: &str, bytes: &[u8]) {
    let text = String::from_utf8_lossy(bytes);
    let text = text.strip_suffix('\r').unwrap_or(&text);
    log(&vg_node::log::relay(vg_node::log::format(), name, text));
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::sync::{Arc, Mutex};

    #[test]
    fn lines_of_every_stream_arrive_whole_and_the_last_without_a_newline_too() {
        let got = Arc::new(Mutex::new(Vec::<String>::new()));
        let sink = got.clone();
        let relay = Relay::start(Arc::new(move |l: &str| {
            sink.lock().expect("lock").push(l.to_owned())
        }))
        .expect("relay");
        let mut writers = Vec::new();
        for name in ["a", "b"] {
            let (r, w) = nix::unistd::pipe().expect("pipe");
            relay.add(name, r);
            writers.push(File::from(w));
        }
        // A line written in two pieces, lines of both streams, a tail without newline.
        writers[0].write_all(b"one ha").expect("write");
        writers[1].write_all(b"b's line\n").expect("write");
        std::thread::sleep(Duration::from_millis(50));
        writers[0].write_all(b"lf\ntwo\ntail").expect("write");
        drop(writers);
        drop(relay);
        let mut got = got.lock().expect("lock").clone();
        got.sort();
        let text = got.join("|");
        for want in ["one half", "two", "tail", "b's line"] {
            assert!(got.iter().any(|l| l.ends_with(want)), "{want:?} in {text}");
        }
        assert_eq!(got.len(), 4, "{text}");
        assert!(
            got.iter().all(|l| l.contains("[a]") || l.contains("[b]")),
            "{text}"
        );
    }
}
