//! What the system tests share: the repository's paths, the workspace's
//! binaries, public scenarios, free ports, child processes killed on drop,
//! and waiting under a timeout (every wait is bounded, so a broken test fails
//! instead of hanging; nothing sleeps a fixed time to let the system settle).

use petrel_core::scenario::Scenario;
use std::future::Future;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The repository's root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `$PETREL_PYTHON`, else the virtual environment `scripts/test` makes.
pub fn python() -> PathBuf {
    let p = std::env::var_os("PETREL_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("tools/.venv/bin/python"));
    assert!(
        p.exists(),
        "{} is missing: python3 -m venv tools/.venv && tools/.venv/bin/pip install -r tools/requirements.txt",
        p.display()
    );
    p
}

/// A public scenario, `scenarios/<name>.toml`.
pub fn scenario(name: &str) -> Scenario {
    Scenario::load(root().join("scenarios").join(format!("{name}.toml"))).expect("a public scenario")
}

/// A binary of the workspace, from the target directory this test runs in.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    // target/<profile>/deps/<test>-<hash>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test runs from target/<profile>/deps");
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace's binaries first (scripts/test does, or \
         cargo build --release --workspace)",
        p.display()
    );
    p
}

/// `f`, or a panic naming `what` after `secs` seconds.
pub async fn within<T>(secs: u64, what: &str, f: impl Future<Output = T>) -> T {
    tokio::time::timeout(Duration::from_secs(secs), f)
        .await
        .unwrap_or_else(|_| panic!("{what} did not finish within {secs} s"))
}

/// Polls `cond` every 20 ms until it holds; panics naming `what` after `timeout`.
pub async fn eventually(timeout: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(
            Instant::now() < deadline,
            "{what}: not after {:.1} s",
            timeout.as_secs_f64()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A free loopback TCP port (bound and released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .expect("binding a loopback port")
        .local_addr()
        .expect("the bound address")
        .port()
}

/// Waits until something listens on loopback `port`.
pub fn wait_for_port(port: u16, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < deadline,
            "{what} is not listening on {port} after 20 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `petrel-router` with the deployment's configuration (deploy/router.json5:
/// authentication, access control) listening on `endpoint`, with `extra`
/// flags; returns once the port takes connections.
pub fn deployment_router(procs: &mut Procs, endpoint: &str, port: u16, extra: &[&std::ffi::OsStr]) {
    procs.spawn(
        "router",
        Command::new(bin("petrel-router"))
            .args(["-c", "deploy/router.json5", "--listen", endpoint])
            .args(extra)
            .current_dir(root()),
    );
    wait_for_port(port, "petrel-router with the deployment's configuration");
}

/// Children killed on drop, so a failing test leaves nothing running.
#[derive(Default)]
pub struct Procs(pub Vec<(String, Child)>);

impl Procs {
    pub fn spawn(&mut self, name: &str, cmd: &mut Command) {
        let child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        self.0.push((name.to_string(), child));
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
