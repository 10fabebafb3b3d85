//! Which deployments run on this machine: each holds its prefix with an exclusive lock
//! on a file of [`lock_dir`] (the kernel lets go when the holder dies, however it dies),
//! so two deployments never share a prefix, and `vg ps` lists the live ones; its output
//! folder is held the same way, so two never write one folder.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

/// Where the prefix locks are: `$TMPDIR/viewgraph-prefixes`.
pub fn lock_dir() -> PathBuf {
    std::env::temp_dir().join("viewgraph-prefixes")
}

/// A deployment's hold on its prefix: an exclusive `flock` on a file named after it in
/// the temporary folder, held for the deployment's life (the kernel lets go when the
/// process dies, however it dies). The file holds the holder's pid, for the message.
#[derive(Debug)]
pub struct PrefixLock {
    _lock: nix::fcntl::Flock<std::fs::File>,
}

impl PrefixLock {
    /// Takes the lock on `prefix`, or says who holds it (`Ok(Err(pid))`).
    pub fn take(prefix: &str) -> Result<std::result::Result<PrefixLock, String>> {
        let name = format!("{}.lock", prefix.replace('/', "%"));
        Ok(take_lock(&name)?.map(|lock| PrefixLock { _lock: lock }))
    }
}

/// A deployment's hold on its output folder, as [`PrefixLock`] on its prefix: two runs
/// writing one folder (`vg run` twice with the default `--out`) would mix their graph,
/// journal and state files. The lock file is named after the folder's canonical path.
#[derive(Debug)]
pub struct OutLock {
    _lock: nix::fcntl::Flock<std::fs::File>,
}

impl OutLock {
    /// Takes the lock on the folder `out` (which exists), or says who holds it
    /// (`Ok(Err(pid))`).
    pub fn take(out: &std::path::Path) -> Result<std::result::Result<OutLock, String>> {
        let canonical = out
            .canonicalize()
            .with_context(|| format!("{}: cannot resolve", out.display()))?;
        Ok(take_lock(&out_lock_name(&canonical))?.map(|lock| OutLock { _lock: lock }))
    }

    /// Creates the folder `out` if need be, takes its lock — refused with one line
    /// naming the holder's pid (an input error) while a running deployment or `vg
    /// explore` writes there — and only then checks it can be written: nothing in a
    /// folder someone else holds is touched.
    pub fn hold(out: &std::path::Path) -> Result<OutLock> {
        vg_node::process::create_out(out)?;
        let lock = match OutLock::take(out)? {
            Ok(lock) => lock,
            Err(holder) => {
                return Err(vg_node::process::input(format!(
                    "--out {}: a running deployment writes there (pid {holder}); stop it or give another --out",
                    out.display()
                )));
            }
        };
        vg_node::process::check_writable(out)?;
        Ok(lock)
    }
}

/// The lock file's name for the folder at `canonical`: the path with its slashes
/// escaped, ending `.out` (not `.lock`: `vg ps` lists those as prefixes); a path too long
/// for a file name keeps its last 150 bytes' worth of characters after a hash of the
/// whole (FNV-1a), so that no two folders share a name and none is refused for length.
fn out_lock_name(canonical: &std::path::Path) -> String {
    let escaped = canonical
        .to_string_lossy()
        .replace('%', "%25")
        .replace('/', "%");
    if escaped.len() <= 200 {
        return format!("{escaped}.out");
    }
    let hash = escaped.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    let mut tail = escaped.len() - 150;
    while !escaped.is_char_boundary(tail) {
        tail += 1;
    }
    format!("{hash:016x}-{}.out", &escaped[tail..])
}

/// An exclusive `flock` on the file `name` of [`lock_dir`], with this process's pid
/// written into it; `Ok(Err(pid))` when a live process holds it.
fn take_lock(name: &str) -> Result<std::result::Result<nix::fcntl::Flock<std::fs::File>, String>> {
    use std::io::{Read, Seek, Write};
    let dir = lock_dir();
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(name);
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    match nix::fcntl::Flock::lock(file, nix::fcntl::FlockArg::LockExclusiveNonblock) {
        Ok(mut lock) => {
            lock.set_len(0)?;
            lock.rewind()?;
            write!(lock, "{}", std::process::id())?;
            Ok(Ok(lock))
        }
        Err((mut file, _)) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            Ok(Err(holder.trim().to_owned()))
        }
    }
}

/// A process of a deployment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Member {
    /// Its executable's name.
    pub name: String,
    /// Its pid.
    pub pid: u32,
}

/// A live deployment (docs/json.md, `vg ps`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Deployment {
    /// Its service-name prefix.
    pub prefix: String,
    /// The pid of the `vg launch` / `vg run` holding it.
    pub pid: u32,
    /// Seconds since it took the prefix.
    pub uptime_s: f64,
    /// The processes it started (its children), by pid.
    pub processes: Vec<Member>,
}

/// The deployments running on this machine, by prefix.
pub fn deployments() -> Result<Vec<Deployment>> {
    let dir = lock_dir();
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(prefix) = name.strip_suffix(".lock").map(|p| p.replace('%', "/")) else {
            continue;
        };
        // A lock nobody holds is a deployment that ended.
        let Some(holder) = holder(&entry.path()) else {
            continue;
        };
        let Ok(pid) = holder.parse::<u32>() else {
            continue;
        };
        out.push(Deployment {
            prefix,
            pid,
            // The holder wrote its pid into the file when it took the lock.
            uptime_s: entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .map_or(0.0, |d| d.as_secs_f64()),
            processes: children(pid),
        });
    }
    out.sort_by(|a, b| a.prefix.cmp(&b.prefix));
    Ok(out)
}

/// What the lock file at `path` says of its holder, if a live process holds it: the
/// lock is tried (and let go at once), the file left as it is.
fn holder(path: &std::path::Path) -> Option<String> {
    use std::io::Read;
    let file = std::fs::File::open(path).ok()?;
    match nix::fcntl::Flock::lock(file, nix::fcntl::FlockArg::LockSharedNonblock) {
        Ok(_free) => None,
        Err((mut file, _)) => {
            let mut text = String::new();
            file.read_to_string(&mut text).ok()?;
            Some(text.trim().to_owned())
        }
    }
}

/// Fields of `/proc/PID/stat` after the command name (which may hold spaces).
fn stat_fields(pid: u32) -> Option<Vec<String>> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = text.rsplit_once(')')?.1;
    Some(after.split_whitespace().map(str::to_owned).collect())
}

/// The live children of `pid`, by pid.
fn children(pid: u32) -> Vec<Member> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut out: Vec<Member> = entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&p| {
            // The parent pid is field 4 (index 1 after the name).
            stat_fields(p).and_then(|f| f.get(1)?.parse::<u32>().ok()) == Some(pid)
        })
        .map(|p| Member {
            name: std::fs::read_to_string(format!("/proc/{p}/comm"))
                .map(|n| n.trim().to_owned())
                .unwrap_or_default(),
            pid: p,
        })
        .collect();
    out.sort_by_key(|m| m.pid);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder's lock name is a file name for any path: short paths read as the path,
    /// long ones are cut to a length every file system takes, and stay apart.
    #[test]
    fn out_lock_names_fit_a_file_name_and_stay_apart() {
        let short = out_lock_name(std::path::Path::new("/tmp/out/run"));
        assert_eq!(short, "%tmp%out%run.out");
        let deep = |leaf: &str| {
            let mut p = std::path::PathBuf::from("/");
            for k in 0..60 {
                p.push(format!("folder-{k}-é"));
            }
            p.push(leaf);
            out_lock_name(&p)
        };
        let (a, b) = (deep("a"), deep("b"));
        assert!(a.len() <= 255 && b.len() <= 255, "{a}");
        assert_ne!(a, b);
        assert!(a.ends_with("%a.out"), "{a}");
        assert!(!a.ends_with(".lock") && !short.ends_with(".lock"));
    }
}
