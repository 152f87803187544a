//! The service binaries: their help answers, and bad input is refused with a
//! clear error before anything touches the bus.

use petrel_system_tests::{bin, free_port, root, wait_for_port};
use std::path::Path;
use std::process::Command;

fn run(exe: &Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(exe).args(args).output().expect("running the binary");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn every_binary_explains_itself_and_its_keys() {
    for (name, key) in [
        ("petrel-relay", "petrel/<d>/state/raw"),
        ("petrel-tracker", "petrel/<d>/obstacles/detections"),
        ("petrel-projector", "petrel/svc/projector/<id>"),
        ("petrel-edge", "petrel/<d>/cmd"),
        ("petrel-sim", "petrel/<d>/state/raw"),
        ("petrel-ctl", "status"),
        ("petrel-router", "zenohd"),
    ] {
        let (ok, text) = run(&bin(name), &["--help"]);
        assert!(ok, "{name} --help failed: {text}");
        assert!(text.contains(key), "{name} --help does not mention {key}: {text}");
        if name != "petrel-ctl" {
            for flag in ["--mode", "--connect", "--listen", "--config", "--cfg"] {
                assert!(text.contains(flag), "{name} lacks the shared flag {flag}");
            }
        }
    }
}

#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let (ok, text) = run(&bin("petrel-relay"), &["--dim", "5"]);
    assert!(!ok && text.contains("--dim must be 2 or 3"), "{text}");
    let (ok, text) = run(&bin("petrel-edge"), &["--dim", "2", "--drone", "a/b"]);
    assert!(!ok && text.contains("not one key chunk"), "{text}");
    let (ok, text) = run(&bin("petrel-sim"), &["--scenario", "no/such/file.toml"]);
    assert!(!ok && text.contains("no/such/file.toml"), "{text}");
    let (ok, text) = run(&bin("petrel-tracker"), &["--dim", "2", "--dt=-1"]);
    assert!(!ok && text.contains("--dt"), "{text}");
    let (ok, text) = run(&bin("petrel-tracker"), &["--dim", "2", "--peer-radius", "0.3"]);
    assert!(!ok && text.contains("--peer-radius needs --fleet"), "{text}");
    let (ok, text) = run(&bin("petrel-tracker"), &["--dim", "2", "--fleet", "--peer-radius=-1"]);
    assert!(!ok && text.contains("--peer-radius"), "{text}");
    // A fleet that does not fit, and no fleet at all, before anything starts.
    let d1 = root().join("scenarios/dynamic-1.toml");
    let d1 = d1.to_str().expect("a UTF-8 path");
    let (ok, text) = run(&bin("petrel"), &["run", "-s", d1, "--drones", "12"]);
    assert!(!ok && text.contains("outside the workspace"), "{text}");
    let (ok, text) = run(&bin("petrel"), &["run", "-s", d1, "--drones", "0"]);
    assert!(!ok && text.contains("at least 1"), "{text}");
    let (ok, text) = run(
        &bin("petrel"),
        &["load", "-s", d1, "--drones", "1,2", "--drone-spacing", "0.1"],
    );
    assert!(!ok && text.contains("spacing"), "{text}");
    // A comparison needs two different planners, and --replot a comparison.
    let out = std::env::temp_dir().join(format!("petrel-compare-{}", std::process::id()));
    let out = out.to_str().expect("a UTF-8 path");
    let (ok, text) = run(&bin("petrel"), &["compare", "-s", d1, "-p", "dsafempc", "-o", out]);
    assert!(!ok && text.contains("at least two planners"), "{text}");
    let (ok, text) = run(&bin("petrel"), &["compare", "-s", d1, "-p", "petrel,petrel", "-o", out]);
    assert!(!ok && text.contains("named twice"), "{text}");
    let (ok, text) = run(
        &bin("petrel"),
        &["compare", "-s", d1, "-p", "dsafempc,petrel", "-o", out, "--replot"],
    );
    assert!(!ok && text.contains("dynamic-1--compare.json"), "{text}");
    let (ok, text) = run(&bin("petrel-relay"), &["--dim", "2", "--cfg", "nonsense"]);
    assert!(!ok && text.contains("KEY:VALUE"), "{text}");
    let (ok, text) = run(&bin("petrel-ctl"), &["goal", "1"]);
    assert!(!ok, "a one-coordinate goal was accepted: {text}");
    let (ok, text) = run(&bin("petrel-edge"), &["--dim", "2", "--vehicle", "udpin:0.0.0.0:14540"]);
    assert!(!ok && text.contains("expected mavlink:<address>"), "{text}");
    let (ok, text) = run(
        &bin("petrel-edge"),
        &[
            "--dim",
            "2",
            "--vehicle",
            "mavlink:udpin:0.0.0.0:14540",
            "--origin-ned",
            "1,2",
        ],
    );
    assert!(!ok && text.contains("three finite numbers"), "{text}");
    let (ok, text) = run(&bin("petrel-vehicle-sim"), &["--start-ned", "1,nan,0"]);
    assert!(!ok && text.contains("three finite numbers"), "{text}");
    let (ok, text) = run(&bin("petrel-vehicle-sim"), &["--tau", "0"]);
    assert!(!ok && text.contains("--tau"), "{text}");
    let (ok, text) = run(&bin("petrel-vehicle-sim"), &["--help"]);
    assert!(
        ok && text.contains("COM_OF_LOSS_T") && text.contains("--refuse-offboard"),
        "{text}"
    );
    // Recordings: a missing file, a file that is not MCAP, a bad speed, a
    // bad key expression, each named; nothing touches the bus.
    let (ok, text) = run(&bin("petrel"), &["replay", "no/such/flight.mcap"]);
    assert!(!ok && text.contains("no/such/flight.mcap does not exist"), "{text}");
    let (ok, text) = run(&bin("petrel"), &["replay", "Cargo.toml", "--speed", "0"]);
    assert!(!ok && text.contains("--speed must be a positive number"), "{text}");
    let not_mcap = std::env::temp_dir().join(format!("petrel-not-mcap-{}.mcap", std::process::id()));
    std::fs::write(&not_mcap, b"not an mcap file").unwrap();
    let (ok, text) = run(&bin("petrel"), &["replay", not_mcap.to_str().unwrap()]);
    let _ = std::fs::remove_file(&not_mcap);
    assert!(!ok && text.contains("is not an MCAP file"), "{text}");
    let out = std::env::temp_dir().join(format!("petrel-bad-keys-{}.mcap", std::process::id()));
    let (ok, text) = run(
        &bin("petrel"),
        &["record", "--out", out.to_str().unwrap(), "--keys", "petrel//x"],
    );
    assert!(!ok && text.contains("is not a key expression"), "{text}");
    let (ok, text) = run(&bin("petrel"), &["record", "--help"]);
    assert!(ok && text.contains("Foxglove") && text.contains("--keys"), "{text}");
}

#[test]
fn a_service_stops_cleanly_on_sigterm() {
    use std::time::{Duration, Instant};
    let port = free_port();
    let mut child = Command::new(bin("petrel-relay"))
        .args(["--dim", "2", "--listen", &format!("tcp/127.0.0.1:{port}")])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_port(port, "the relay");
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the relay did not stop within 10 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let err = std::io::read_to_string(child.stderr.take().unwrap()).unwrap();
    assert!(status.success(), "exit {status} after SIGTERM: {err}");
    assert!(err.contains("shutting down"), "{err}");
}

/// `petrel run` with `args` (and a report folder of its own, removed after),
/// killed after `limit_s`: whether it succeeded, and its output.
fn petrel_run(args: &[&str], limit_s: u64) -> (bool, String) {
    let report = std::env::temp_dir().join(format!(
        "petrel-run-{}-{}",
        std::process::id(),
        args.join("-").replace('/', "_")
    ));
    let mut child = Command::new(bin("petrel"))
        .arg("run")
        .args(args)
        .arg("--report")
        .arg(&report)
        .env("RAYON_NUM_THREADS", "2")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("running petrel run");
    let started = std::time::Instant::now();
    while child.try_wait().expect("waiting for petrel run").is_none() {
        if started.elapsed() > std::time::Duration::from_secs(limit_s) {
            let _ = child.kill();
            let out = child.wait_with_output().expect("the output of petrel run");
            panic!(
                "petrel run {args:?} did not finish in {limit_s} s: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let out = child.wait_with_output().expect("the output of petrel run");
    let _ = std::fs::remove_dir_all(&report);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn the_cli_flies_a_mission_over_three_replicas_with_every_share_answered() {
    // `petrel run` runs zenoh's runtimes on one thread of their own (see
    // the CLI's `ZENOH_RUNTIME` default): three replicas' shares and their
    // replies each call must pass on it without a share timing out (every
    // message sent express once filled zenoh's queues there and blocked it,
    // each call's shares then waiting out their deadline).
    let sc = root().join("scenarios/static.toml");
    let (ok, text) = petrel_run(&["-s", sc.to_str().expect("a UTF-8 path"), "--projectors", "3"], 240);
    assert!(ok, "{text}");
    assert!(text.contains("goal reached"), "{text}");
    assert!(text.contains("3.0 shares a call"), "{text}");
    assert!(!text.contains("no reply before the deadline"), "{text}");
}

#[test]
fn the_cli_flies_a_structure_of_a_hundred_primitives_through_the_services() {
    // The platform deck's forecast (100 spheres, 107 KB) is fragmented by
    // zenoh. With zenoh's default queues (2 batches) and the CLI's
    // one-thread layout, the tracker's callback could not get its third
    // fragment out: every forecast was dropped, no plan was ever made, and
    // the simulator stepped once per step timeout.
    let sc = root().join("scenarios/own/deck-3d.toml");
    let (ok, text) = petrel_run(
        &[
            "-s",
            sc.to_str().expect("a UTF-8 path"),
            "-p",
            "dsafempc",
            "--projectors",
            "1",
            "--step-timeout",
            "2",
        ],
        240,
    );
    assert!(ok, "{text}");
    assert!(text.contains("goal reached"), "{text}");
    assert!(!text.contains("may be dropped"), "{text}");
}
