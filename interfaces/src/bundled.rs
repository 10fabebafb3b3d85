//! The worlds and launch files shipped in the repository (`worlds/`, `launch/`),
//! compiled in, so that `vg eval homing` or `vg launch launch/sim.toml` work from any
//! directory: a path that names no file but spells a shipped one as the repository
//! does is read from the copy compiled in. A file that exists always wins.

use std::borrow::Cow;
use std::path::Path;

/// Every shipped file: its path in the repository and its text.
pub const FILES: &[(&str, &str)] = &[
    (
        "launch/khepera-emu.toml",
        include_str!("../../launch/khepera-emu.toml"),
    ),
    (
        "launch/khepera.toml",
        include_str!("../../launch/khepera.toml"),
    ),
    (
        "launch/mirror-640x480.toml",
        include_str!("../../launch/mirror-640x480.toml"),
    ),
    (
        "launch/replay.toml",
        include_str!("../../launch/replay.toml"),
    ),
    (
        "launch/sim-pinned.toml",
        include_str!("../../launch/sim-pinned.toml"),
    ),
    ("launch/sim.toml", include_str!("../../launch/sim.toml")),
    (
        "launch/two-hosts.toml",
        include_str!("../../launch/two-hosts.toml"),
    ),
    ("worlds/empty.toml", include_str!("../../worlds/empty.toml")),
    (
        "worlds/fig7-2d.toml",
        include_str!("../../worlds/fig7-2d.toml"),
    ),
    (
        "worlds/fig7-coarse.toml",
        include_str!("../../worlds/fig7-coarse.toml"),
    ),
    (
        "worlds/fig7-waves.toml",
        include_str!("../../worlds/fig7-waves.toml"),
    ),
    ("worlds/hall.toml", include_str!("../../worlds/hall.toml")),
    ("worlds/open.toml", include_str!("../../worlds/open.toml")),
    (
        "worlds/triangles.toml",
        include_str!("../../worlds/triangles.toml"),
    ),
];

/// The compiled-in copy of the shipped file `path` names (`worlds/hall.toml`,
/// `./launch/sim.toml`), if it is one.
pub fn shipped(path: &Path) -> Option<&'static str> {
    let p = path.strip_prefix(".").unwrap_or(path);
    FILES
        .iter()
        .find(|(name, _)| Path::new(name) == p)
        .map(|(_, text)| *text)
}

/// Reads the text file `path`, or the shipped file it names when there is no such file.
/// The error is one line: what failed, where it looked, which files are shipped.
pub fn read(path: &Path) -> Result<Cow<'static, str>, String> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Cow::Owned(text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => match shipped(path) {
            Some(text) => Ok(Cow::Borrowed(text)),
            None => {
                let looked = std::env::current_dir()
                    .map(|d| d.join(path).display().to_string())
                    .unwrap_or_else(|_| path.display().to_string());
                let kind = path
                    .parent()
                    .and_then(|d| d.to_str())
                    .map(|d| d.trim_start_matches("./"))
                    .filter(|d| *d == "worlds" || *d == "launch");
                let names: Vec<&str> = FILES
                    .iter()
                    .map(|(n, _)| *n)
                    .filter(|n| kind.is_none_or(|k| n.starts_with(k)))
                    .collect();
                Err(format!(
                    "cannot read: {e} (looked for {looked}; shipped with vg and found from any \
                     directory: {})",
                    names.join(", ")
                ))
            }
        },
        Err(e) => Err(format!("cannot read: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every file in worlds/ and launch/ is compiled in, as it is on disk.
    #[test]
    fn every_shipped_file_is_compiled_in_as_it_is() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut on_disk = Vec::new();
        for dir in ["worlds", "launch"] {
            for entry in std::fs::read_dir(root.join(dir)).expect("folder").flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if name.ends_with(".toml") {
                    let rel = format!("{dir}/{name}");
                    let text = std::fs::read_to_string(entry.path()).expect("read");
                    assert_eq!(shipped(Path::new(&rel)), Some(text.as_str()), "{rel}");
                    on_disk.push(rel);
                }
            }
        }
        on_disk.sort();
        let mut compiled: Vec<&str> = FILES.iter().map(|(n, _)| *n).collect();
        compiled.sort();
        assert_eq!(compiled, on_disk);
    }

    #[test]
    fn a_missing_file_says_where_it_looked_and_what_is_shipped() {
        let e = read(Path::new("worlds/nope.toml")).expect_err("missing");
        assert!(
            e.contains("nope.toml") && e.contains("worlds/triangles.toml"),
            "{e}"
        );
        assert!(!e.contains("launch/sim.toml"), "only the worlds: {e}");
        assert!(shipped(Path::new("./worlds/hall.toml")).is_some());
        assert!(shipped(Path::new("/elsewhere/worlds/hall.toml")).is_none());
    }
}
