//! Seeded generators: one per (scenario, seed, trial), so a trial is
//! reproducible to the bit on any machine (ChaCha8 is portable).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// FNV-1a of a string: a stable hash (std's hasher is randomised per process).
pub fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// SplitMix64 finaliser, to spread the bits of a combined seed.
pub fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// The generator of one trial of a scenario; `stream` separates independent
/// users (0: the world and the sensors, 1: the planner's own sampling).
pub fn trial_rng(scenario: &str, seed: u64, trial: u64, stream: u64) -> ChaCha8Rng {
    let s = splitmix(fnv1a(scenario) ^ splitmix(seed) ^ splitmix(trial.wrapping_add(0x5151)));
    let mut rng = ChaCha8Rng::seed_from_u64(s);
    rng.set_stream(stream);
    rng
}
