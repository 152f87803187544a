//! The scenario loader on arbitrary text: no input may panic; a refusal is
//! a `ScenarioError`, and a scenario it accepts can be drawn (a trial's
//! start, goal and obstacles) and its obstacles followed without a panic or
//! a non-finite number.
#![no_main]

use libfuzzer_sys::fuzz_target;
use petrel_core::scenario::Scenario;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(s) = Scenario::parse(text, "fuzz.toml") else {
        return;
    };
    let (world, _) = s.draw_trial(0, 0);
    assert!(
        world.start.iter().chain(&world.goal).all(|x| x.is_finite()),
        "an accepted scenario drew a non-finite start or goal"
    );
    for t in [0.0, 0.5, 7.3] {
        let c = world.reference_clearance(&world.start, s.robot.radius, t);
        assert!(!c.is_nan(), "the clearance of an accepted scenario is NaN at t = {t}");
    }
});
