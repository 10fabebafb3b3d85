//! One macro makes a cargo-fuzz target of a [`vg_fuzz_targets::Target`]: libFuzzer's
//! mutations, with the checksums recomputed after half of them (so that damage behind a
//! CRC reaches the decoder), and [`vg_fuzz_targets::run`] on every input.

pub use libfuzzer_sys;
pub use vg_fuzz_targets;

/// `vg_fuzz::target!(Graph);` in a `#![no_main]` target file.
#[macro_export]
macro_rules! target {
    ($t:ident) => {
        const TARGET: $crate::vg_fuzz_targets::Target = $crate::vg_fuzz_targets::Target::$t;

        $crate::libfuzzer_sys::fuzz_target!(|data: &[u8]| {
            $crate::vg_fuzz_targets::run(TARGET, data);
        });

        $crate::libfuzzer_sys::fuzz_mutator!(
            |data: &mut [u8], size: usize, max_size: usize, seed: u32| {
                let n = $crate::libfuzzer_sys::fuzzer_mutate(data, size, max_size);
                if seed % 2 == 0 {
                    $crate::vg_fuzz_targets::fix_checksums(TARGET, &mut data[..n]);
                }
                n
            }
        );
    };
}
