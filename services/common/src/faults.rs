//! Faults injected into this process's message intake, for the embedded
//! mission (`petrel run --fault`): every service takes its messages through
//! [`crate::accept`], which drops a message whose key is blocked
//! (`freeze-state`, `drop-detections`) or, with probability `loss`, any
//! message (a lossy link; seeded, so a run can be repeated). Nothing is set
//! in a deployed service: the gate is open unless a mission sets it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// Whether anything is set: every message takes this path, and a deployed
/// service never sets it, so it costs one load instead of a lock.
static ARMED: AtomicBool = AtomicBool::new(false);

struct Gate {
    blocked: Vec<String>,
    exempt: Vec<String>,
    loss: f64,
    rng: u64,
    dropped: u64,
}

static GATE: Mutex<Gate> = Mutex::new(Gate {
    blocked: Vec::new(),
    exempt: Vec::new(),
    loss: 0.0,
    rng: 0,
    dropped: 0,
});

fn gate() -> std::sync::MutexGuard<'static, Gate> {
    crate::lock(&GATE)
}

fn arm(g: &Gate) {
    ARMED.store(!g.blocked.is_empty() || g.loss > 0.0, Ordering::Release);
}

/// Drops every message on `key` (exact) until [`unblock`].
pub fn block(key: &str) {
    let mut g = gate();
    if !g.blocked.iter().any(|k| k == key) {
        g.blocked.push(key.to_string());
    }
    arm(&g);
}

pub fn unblock(key: &str) {
    let mut g = gate();
    g.blocked.retain(|k| k != key);
    arm(&g);
}

/// Drops each message with probability `p` (0 turns it off), from `seed`.
pub fn set_loss(p: f64, seed: u64) {
    let mut g = gate();
    g.loss = if p.is_finite() { p.clamp(0.0, 1.0) } else { 0.0 };
    g.rng = seed ^ 0x9E37_79B9_7F4A_7C15;
    arm(&g);
}

/// The loss spares messages on `key` (exact): a link that is not the bus's.
pub fn exempt_from_loss(key: &str) {
    let mut g = gate();
    if !g.exempt.iter().any(|k| k == key) {
        g.exempt.push(key.to_string());
    }
}

/// Opens the gate again and forgets the count.
pub fn clear() {
    let mut g = gate();
    g.blocked.clear();
    g.exempt.clear();
    g.loss = 0.0;
    g.dropped = 0;
    arm(&g);
}

/// Messages dropped so far.
pub fn dropped() -> u64 {
    gate().dropped
}

/// Whether the message on `key` is dropped.
pub(crate) fn drops(key: &str) -> bool {
    if !ARMED.load(Ordering::Acquire) {
        return false;
    }
    let mut g = gate();
    let blocked = g.blocked.iter().any(|k| k == key);
    let lost = g.loss > 0.0 && !g.exempt.iter().any(|k| k == key) && {
        // splitmix64: the draws of one seed are the same on every run.
        g.rng = g.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = g.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 / (1u64 << 53) as f64) < g.loss
    };
    if blocked || lost {
        g.dropped += 1;
    }
    blocked || lost
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocked_keys_and_seeded_loss() {
        clear();
        block("petrel/d1/state/raw");
        assert!(drops("petrel/d1/state/raw") && !drops("petrel/d1/plan"));
        unblock("petrel/d1/state/raw");
        assert!(!drops("petrel/d1/state/raw"));
        set_loss(0.2, 7);
        let first: Vec<bool> = (0..2000).map(|_| drops("k")).collect();
        let rate = first.iter().filter(|d| **d).count() as f64 / 2000.0;
        assert!((0.17..0.23).contains(&rate), "{rate}");
        set_loss(0.2, 7);
        let again: Vec<bool> = (0..2000).map(|_| drops("k")).collect();
        assert_eq!(first, again, "the same seed drops the same messages");
        exempt_from_loss("spared");
        assert!((0..200).all(|_| !drops("spared")));
        clear();
        assert!(!drops("k") && dropped() == 0);
    }
}
