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

#[test]
fn a_service_stops_cleanly_on_sigterm() {
    use std::time::{Duration, Instant};
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_petrel-relay"))
        .args(["--dim", "2", "--listen", &format!("tcp/127.0.0.1:{port}")])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Up once it listens.
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "the relay never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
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
