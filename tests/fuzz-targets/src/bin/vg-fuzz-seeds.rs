//! `vg-fuzz-seeds DIR`: writes the seed inputs of every decoder target into
//! `DIR/<target>/seed-<k>`, the corpus folders `cargo fuzz run` starts from.

use std::path::PathBuf;
use std::process::ExitCode;

use vg_fuzz_targets::{Target, seeds};

fn main() -> ExitCode {
    let Some(dir) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: vg-fuzz-seeds DIR");
        return ExitCode::from(2);
    };
    for t in Target::ALL {
        let folder = dir.join(t.name());
        let written = std::fs::create_dir_all(&folder).and_then(|()| {
            seeds(t)
                .iter()
                .enumerate()
                .try_for_each(|(k, s)| std::fs::write(folder.join(format!("seed-{k}")), s))
        });
        if let Err(e) = written {
            eprintln!("vg-fuzz-seeds: {}: {e}", folder.display());
            return ExitCode::from(1);
        }
    }
    ExitCode::SUCCESS
}
