//! The fuzz targets on the stable toolchain: every decoder of outside input takes its
//! valid seeds, and survives them damaged — truncated, bit-flipped, bytes overwritten,
//! length fields edited, bytes inserted or cut — with the checksums recomputed half the
//! time so that the decoder behind them is reached. `run` panics if a decoder breaks
//! its contract; a panic here is a finding (shrunk by proptest), to become a
//! regression test below.

use proptest::prelude::*;
use vg_fuzz_targets::{Target, fix_checksums, run, seeds};

#[test]
fn every_seed_is_accepted() {
    for t in Target::ALL {
        let s = seeds(t);
        assert!(!s.is_empty(), "{} has seeds", t.name());
        for (k, seed) in s.iter().enumerate() {
            assert!(run(t, seed), "{} seed {k} is refused", t.name());
        }
    }
}

/// One damage to an input.
#[derive(Debug, Clone)]
enum Damage {
    Truncate(usize),
    FlipBit(usize, u8),
    Overwrite(usize, u8),
    /// A little-endian u32 written over 4 bytes (a length field, a count, a size).
    Length(usize, u32),
    Insert(usize, Vec<u8>),
    Cut(usize, usize),
}

fn damage() -> impl Strategy<Value = Damage> {
    let at = any::<usize>();
    prop_oneof![
        at.prop_map(Damage::Truncate),
        (at, 0u8..8).prop_map(|(a, b)| Damage::FlipBit(a, b)),
        (at, any::<u8>()).prop_map(|(a, v)| Damage::Overwrite(a, v)),
        (
            at,
            prop_oneof![
                Just(0u32),
                Just(u32::MAX),
                Just(1 << 31),
                0u32..1 << 20,
                any::<u32>()
            ]
        )
            .prop_map(|(a, v)| Damage::Length(a, v)),
        (at, proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(a, b)| Damage::Insert(a, b)),
        (at, 1usize..64).prop_map(|(a, n)| Damage::Cut(a, n)),
    ]
}

fn apply(data: &mut Vec<u8>, d: &Damage) {
    let n = data.len();
    if n == 0 {
        return;
    }
    match *d {
        Damage::Truncate(a) => data.truncate(a % n),
        Damage::FlipBit(a, b) => data[a % n] ^= 1 << b,
        Damage::Overwrite(a, v) => data[a % n] = v,
        Damage::Length(a, v) => {
            let a = a % n;
            for (i, byte) in v.to_le_bytes().iter().enumerate() {
                if let Some(x) = data.get_mut(a + i) {
                    *x = *byte;
                }
            }
        }
        Damage::Insert(a, ref bytes) => {
            let a = a % (n + 1);
            data.splice(a..a, bytes.iter().copied());
        }
        Damage::Cut(a, len) => {
            let a = a % n;
            data.drain(a..(a + len).min(n));
        }
    }
}

fn damaged(t: Target, seed: usize, damages: &[Damage], fix: bool) -> Vec<u8> {
    let all = seeds(t);
    let mut data = all[seed % all.len()].clone();
    for d in damages {
        apply(&mut data, d);
    }
    if fix {
        fix_checksums(t, &mut data);
    }
    data
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    #[test]
    fn damaged_inputs_are_read_or_refused(
        target in 0usize..Target::ALL.len(),
        seed in any::<usize>(),
        damages in proptest::collection::vec(damage(), 1..5),
        fix in any::<bool>(),
    ) {
        let t = Target::ALL[target];
        run(t, &damaged(t, seed, &damages, fix));
    }
}

/// The checksums fixed, an undamaged seed still reads: the fix is the writer's own
/// framing, so damage behind it reaches the decoder.
#[test]
fn fixing_the_checksums_of_a_valid_file_changes_nothing() {
    for t in Target::ALL {
        for seed in seeds(t) {
            let mut fixed = seed.clone();
            fix_checksums(t, &mut fixed);
            assert_eq!(fixed, seed, "{}", t.name());
        }
    }
}

/// Found by `cargo fuzz run recording` against a decoder without an allocation limit: a
/// header record whose string length says 2^64 − 1 made bincode allocate that much
/// before reading it (a "capacity overflow" panic; a smaller lie, an allocation of the
/// size it said). Refused now, allocating nothing of that size.
#[test]
fn regression_a_recording_whose_string_length_lies() {
    let data = [
        0x56, 0x47, 0x52, 0x45, 0x43, 0x00, 0x00, 0x01, 0x01, 0x00, 0x00, 0x00, 0x20, 0x00, 0x00,
        0x00, 0x09, 0xb2, 0x1f, 0x6d, 0x00, 0x39, 0x01, 0x00, 0x00, 0x04, 0x04, 0x41, 0x04, 0x04,
        0x04, 0x04, 0x04, 0x04, 0x65, 0x04, 0x04, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0xfd, 0xff,
        0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff,
    ];
    assert!(!run(Target::Recording, &data));
}
