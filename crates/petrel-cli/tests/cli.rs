//! The `petrel` command end to end: exit codes, reproducibility, the result
//! JSON and the plots.

use std::path::{Path, PathBuf};
use std::process::Command;

fn petrel() -> Command {
    Command::new(env!("CARGO_BIN_EXE_petrel"))
}

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios").join(name)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("petrel-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn an_invalid_scenario_exits_2_and_writes_nothing() {
    let text = std::fs::read_to_string(scenario("static.toml")).unwrap().replacen(
        "center = [3.0, 5.0]",
        "center = [0.9, 5.0]",
        1,
    );
    let bad = tmp("obstacle-on-start.toml");
    std::fs::write(&bad, text).unwrap();
    let out = tmp("never.json");
    let o = petrel()
        .args(["eval", "--scenario"])
        .arg(&bad)
        .args(["--seeds", "1", "--trials", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("obstacle-on-start.toml") && err.contains("obstacle 0") && err.contains("task.start"),
        "{err}"
    );
    assert!(!out.exists(), "an output was written for a refused scenario");
    // The same for `check` and `plot`.
    assert_eq!(petrel().arg("check").arg(&bad).status().unwrap().code(), Some(2));
    let png = tmp("never.png");
    assert_eq!(
        petrel()
            .args(["plot", "-s"])
            .arg(&bad)
            .arg("-o")
            .arg(&png)
            .status()
            .unwrap()
            .code(),
        Some(2)
    );
    assert!(!png.exists());
}

#[test]
fn an_unknown_planner_exits_2() {
    let o = petrel()
        .args(["eval", "-s"])
        .arg(scenario("static.toml"))
        .args(["-p", "teleport", "-o"])
        .arg(tmp("x.json"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("mpc-only"));
}

/// `petrel eval` of mpc-only with the anytime deadline off: a call cut at
/// the deadline depends on the machine's load, and these tests are about
/// what the same arguments give.
fn eval(name: &str, out: &Path) -> serde_json::Value {
    let config = tmp("no-deadline.toml");
    std::fs::write(
        &config,
        "[mpc-only.anytime]\ndeadline_fraction = inf\nevasion_deadline_fraction = inf\n",
    )
    .unwrap();
    let o = petrel()
        .args(["eval", "-q", "-s"])
        .arg(scenario(name))
        .args(["--seeds", "2", "--trials", "2", "--config"])
        .arg(&config)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

#[test]
fn eval_is_reproducible_and_its_aggregates_follow_from_the_trials() {
    let a = eval("dynamic-1.toml", &tmp("a.json"));
    let b = eval("dynamic-1.toml", &tmp("b.json"));
    let outcome = |v: &serde_json::Value| -> Vec<String> {
        v["trials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| {
                format!(
                    "{} {} {} {} {} {} {}",
                    t["seed"],
                    t["trial"],
                    t["goal_reached"],
                    t["collision"],
                    t["safety_violation"],
                    t["steps"],
                    t["min_clearance"]
                )
            })
            .collect()
    };
    assert_eq!(outcome(&a), outcome(&b), "same arguments, different outcomes");
    for key in [
        "scenario",
        "planner",
        "seeds",
        "trials_per_seed",
        "gr",
        "scgr",
        "collisions",
        "safety_violations",
        "time_per_action_ms",
    ] {
        assert!(a.get(key).is_some(), "missing {key}");
    }
    let trials = a["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 4);
    // GR per seed, then mean and population std.
    let per_seed: Vec<f64> = (0..2)
        .map(|s| {
            let of: Vec<_> = trials.iter().filter(|t| t["seed"] == s).collect();
            of.iter().filter(|t| t["goal_reached"] == true).count() as f64 / of.len() as f64
        })
        .collect();
    let mean = per_seed.iter().sum::<f64>() / 2.0;
    let std = (per_seed.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 2.0).sqrt();
    assert!((a["gr"]["mean"].as_f64().unwrap() - mean).abs() < 1e-12);
    assert!((a["gr"]["std"].as_f64().unwrap() - std).abs() < 1e-12);
    let collisions = trials.iter().filter(|t| t["collision"] == true).count();
    assert_eq!(a["collisions"].as_u64().unwrap() as usize, collisions);
    let actions: usize = trials
        .iter()
        .map(|t| t["time_per_action_ms"].as_array().unwrap().len())
        .sum();
    let steps: u64 = trials.iter().map(|t| t["steps"].as_u64().unwrap()).sum();
    assert_eq!(actions as u64, steps, "one timed planner call per executed control");
}

#[test]
fn plots_are_written_in_2d_and_3d() {
    for (name, file) in [("dynamic-2.toml", "d2.png"), ("turbine-3d.toml", "t3.png")] {
        let out = tmp(file);
        let o = petrel()
            .args(["plot", "-s"])
            .arg(scenario(name))
            .args(["--seed", "1", "--trial", "0", "-o"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(bytes.len() > 20_000, "suspiciously small plot: {} bytes", bytes.len());
    }
}

#[test]
fn scaling_times_every_point_in_a_process_of_its_own_and_draws_them() {
    let out = tmp("scaling");
    let o = petrel()
        .args([
            "scaling",
            "--planners",
            "dsafempc",
            "--actions",
            "2",
            "--candidates",
            "1,2",
        ])
        .args(["--obstacles", "3,5", "--scenario"])
        .arg(scenario("static.toml"))
        .arg("--structure")
        .arg(scenario("own/deck-3d.toml"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let points: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("scaling.json")).unwrap()).unwrap();
    // B = 1, 2; H = 32 (no other horizon's model given); 3 and 5 obstacles.
    let swept: Vec<(String, u64)> = points
        .iter()
        .map(|p| (p["sweep"].as_str().unwrap().to_string(), p["value"].as_u64().unwrap()))
        .collect();
    assert_eq!(swept.len(), 5, "{swept:?}");
    assert_eq!(swept[1], ("candidates B".to_string(), 2));
    assert_eq!(swept[4], ("static obstacles (3D)".to_string(), 5));
    for p in &points {
        assert!(p["median_ms"].as_f64().unwrap() > 0.0, "{p}");
        assert!(p["peak_rss_mib"].as_f64().unwrap() > 1.0, "{p}");
        assert_eq!(p["bench"]["actions"].as_u64(), Some(2), "{p}");
    }
    // The bench of B = 2 ran with 2 candidates: its settings file says so.
    let cfg = std::fs::read_to_string(out.join("points/01-dsafempc.toml")).unwrap();
    assert!(cfg.contains("candidates = 2"), "{cfg}");
    // The structure's nearest obstacles, a valid scenario of that many.
    let three = std::fs::read_to_string(out.join("points/own-deck-3d-3.toml")).unwrap();
    assert_eq!(three.matches("[[obstacle]]").count(), 3, "{three}");
    assert!(std::fs::metadata(out.join("scaling.png")).unwrap().len() > 10_000);
    // More obstacles than the structure has: a clear refusal.
    let o = petrel()
        .args(["scaling", "--planners", "dsafempc", "--obstacles", "500", "--structure"])
        .arg(scenario("own/deck-3d.toml"))
        .arg("-o")
        .arg(tmp("scaling-refused"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("has 100 obstacles"));
}

#[test]
fn a_table_of_variants_names_them_says_what_they_compute_and_plots_them_against_a_setting() {
    let config = tmp("variants.toml");
    std::fs::write(
        &config,
        "[mpc-only-h16]\nbase = \"mpc-only\"\nhorizon = 16\n[mppi-small]\nbase = \"mppi\"\nsamples = 200\nhorizon = 16\n",
    )
    .unwrap();
    let out = tmp("variants-table");
    let o = petrel()
        .args(["table", "--scenarios"])
        .arg(scenario("dynamic-1.toml"))
        .args([
            "--planners",
            "mpc-only,mpc-only-h16,mppi-small",
            "--seeds",
            "1",
            "--trials",
            "1",
            "--versus",
            "horizon",
            "--figure-planner",
            "mpc-only",
            "--config",
        ])
        .arg(&config)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    for row in [
        "| mpc-only-h16 |",
        "| mppi-small |",
        "200 rollouts (1 × 200), no projection",
    ] {
        assert!(md.contains(row), "{row} missing from\n{md}");
    }
    // Each variant's result carries its own name.
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results/dynamic-1--mpc-only-h16.json")).unwrap())
            .unwrap();
    assert_eq!(r["planner"], "mpc-only-h16");
    let png = std::fs::read(out.join("versus-horizon.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    // A setting no planner has a number at is refused, exit 2.
    let o = petrel()
        .args(["table", "--scenarios"])
        .arg(scenario("dynamic-1.toml"))
        .args([
            "--planners",
            "mpc-only",
            "--seeds",
            "1",
            "--trials",
            "1",
            "--versus",
            "no_such",
            "--config",
        ])
        .arg(&config)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--versus no_such"));
}
