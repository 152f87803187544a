//! The service binaries: their help answers, and bad input is refused with a
//! clear error before anything touches the bus.

use std::process::Command;

fn run(bin: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(bin).args(args).output().expect("running the binary");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn every_binary_explains_itself_and_its_keys() {
    for (bin, key) in [
        (env!("CARGO_BIN_EXE_petrel-relay"), "petrel/<d>/state/raw"),
        (env!("CARGO_BIN_EXE_petrel-tracker"), "petrel/<d>/obstacles/detections"),
        (env!("CARGO_BIN_EXE_petrel-projector"), "petrel/svc/projector/<id>"),
        (env!("CARGO_BIN_EXE_petrel-edge"), "petrel/<d>/cmd"),
        (env!("CARGO_BIN_EXE_petrel-sim"), "petrel/<d>/state/raw"),
        (env!("CARGO_BIN_EXE_petrel-ctl"), "status"),
        (env!("CARGO_BIN_EXE_petrel-router"), "zenohd"),
    ] {
        let (ok, text) = run(bin, &["--help"]);
        assert!(ok, "{bin} --help failed: {text}");
        assert!(text.contains(key), "{bin} --help does not mention {key}: {text}");
        if !bin.ends_with("petrel-ctl") {
            for flag in ["--mode", "--connect", "--listen", "--config", "--cfg"] {
                assert!(text.contains(flag), "{bin} lacks the shared flag {flag}");
            }
        }
    }
}

#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let (ok, text) = run(env!("CARGO_BIN_EXE_petrel-relay"), &["--dim", "5"]);
    assert!(!ok && text.contains("--dim must be 2 or 3"), "{text}");
    let (ok, text) = run(env!("CARGO_BIN_EXE_petrel-edge"), &["--dim", "2", "--drone", "a/b"]);
    assert!(!ok && text.contains("not one key chunk"), "{text}");
    let (ok, text) = run(env!("CARGO_BIN_EXE_petrel-sim"), &["--scenario", "no/such/file.toml"]);
    assert!(!ok && text.contains("no/such/file.toml"), "{text}");
    let (ok, text) = run(env!("CARGO_BIN_EXE_petrel-tracker"), &["--dim", "2", "--dt=-1"]);
    assert!(!ok && text.contains("--dt"), "{text}");
    let (ok, text) = run(env!("CARGO_BIN_EXE_petrel-relay"), &["--dim", "2", "--cfg", "nonsense"]);
    assert!(!ok && text.contains("KEY:VALUE"), "{text}");
    let (ok, text) = run(env!("CARGO_BIN_EXE_petrel-ctl"), &["goal", "1"]);
    assert!(!ok, "a one-coordinate goal was accepted: {text}");
}
