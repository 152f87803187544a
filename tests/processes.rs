//! The same mission as separate processes (every service its own binary),
//! connected through a zenoh router on loopback: Petrel's small router, and
//! the upstream `zenohd` 1.10.2.

use petrel_system_tests::{bin, deployment_router, free_port, root, wait_for_port, Procs};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Flies dynamic-1 with every service a process, through the router already
/// listening on `port`.
fn fly_through(port: u16, procs: &mut Procs, tag: &str) {
    let ep = format!("tcp/127.0.0.1:{port}");
    let scenario = root().join("scenarios/dynamic-1.toml");
    let sc = scenario.to_str().unwrap();
    let net = ["--mode", "client", "--connect", ep.as_str()];
    procs.spawn(
        "relay",
        Command::new(bin("petrel-relay")).args(["--scenario", sc]).args(net),
    );
    procs.spawn(
        "tracker",
        Command::new(bin("petrel-tracker"))
            .args(["--scenario", sc, "--kind", "ids"])
            .args(net),
    );
    procs.spawn(
        "projector",
        Command::new(bin("petrel-projector")).args(["--id", "a"]).args(net),
    );
    procs.spawn(
        "sampler",
        Command::new(bin("petrel-sampler"))
            .args(["--scenario", sc, "--planner", "dsafempc"])
            .args(net)
            .current_dir(root()),
    );
    procs.spawn(
        "edge",
        Command::new(bin("petrel-edge")).args(["--scenario", sc]).args(net),
    );
    let report = std::env::temp_dir().join(format!("petrel-processes-{tag}-{}", std::process::id()));
    let mut sim = Command::new(bin("petrel-sim"))
        .args(["--scenario", sc, "--wait-for", "relay,tracker,projector,sampler,edge"])
        .args(["--report", report.to_str().unwrap()])
        .args(net)
        .stdout(Stdio::piped())
        .spawn()
        .expect("starting the simulator");
    let deadline = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(s) = sim.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = sim.kill();
            panic!("the mission through {tag} did not end within 240 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = std::io::read_to_string(sim.stdout.take().unwrap()).unwrap();
    assert!(status.success(), "the mission through {tag} failed ({status}): {out}");
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("result.json")).unwrap()).unwrap();
    let trial = &result["trials"][0];
    assert_eq!(trial["goal_reached"], true, "{out}");
    assert_eq!(trial["collision"], false, "{out}");
    // Every service was still alive at the end.
    for (name, c) in &mut procs.0 {
        assert!(c.try_wait().unwrap().is_none(), "{name} exited during the mission");
    }
    let _ = std::fs::remove_dir_all(report);
}

#[test]
fn a_mission_as_separate_processes_through_petrel_router() {
    let port = free_port();
    let mut procs = Procs::default();
    procs.spawn(
        "router",
        Command::new(bin("petrel-router")).args(["--listen", &format!("tcp/127.0.0.1:{port}")]),
    );
    wait_for_port(port, "petrel-router");
    fly_through(port, &mut procs, "petrel-router");
}

/// The upstream router: `$PETREL_ZENOHD`, else `zenohd` on the PATH, else
/// where `.ci/run` installs it.
fn zenohd() -> PathBuf {
    if let Some(p) = std::env::var_os("PETREL_ZENOHD") {
        return PathBuf::from(p);
    }
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join("zenohd"))
        .find(|p| p.exists());
    let installed = dirs_home().join(".local/zenohd/bin/zenohd");
    on_path.or(installed.exists().then_some(installed)).expect(
        "zenohd 1.10.2 is not installed: `cargo install zenohd@1.10.2 --locked --root ~/.local/zenohd` \
         (or set PETREL_ZENOHD)",
    )
}

fn dirs_home() -> PathBuf {
    PathBuf::from(std::env::var_os("HOME").unwrap_or_else(|| "/root".into()))
}

#[test]
fn a_mission_as_separate_processes_through_upstream_zenohd() {
    let zenohd = zenohd();
    let version = Command::new(&zenohd)
        .arg("--version")
        .output()
        .expect("running zenohd --version");
    let v = String::from_utf8_lossy(&version.stdout);
    assert!(v.contains("1.10.2"), "zenohd is not 1.10.2: {v}");
    let port = free_port();
    let mut procs = Procs::default();
    procs.spawn(
        "zenohd",
        Command::new(&zenohd).args(["--listen", &format!("tcp/127.0.0.1:{port}"), "--no-multicast-scouting"]),
    );
    wait_for_port(port, "zenohd");
    fly_through(port, &mut procs, "zenohd");
}

/// A client session of the router at `port` as `user`.
async fn session_as(port: u16, user: &str) -> zenoh::Session {
    let args = petrel_service::ZenohArgs {
        mode: Some(petrel_service::Mode::Client),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        cfg: vec![
            format!("transport/auth/usrpwd/user:\"{user}\""),
            format!("transport/auth/usrpwd/password:\"{user}-secret\""),
        ],
        ..Default::default()
    };
    petrel_service::open(&args).await.unwrap()
}

/// Whether a put on `key` by `user` reaches a subscriber.
async fn delivered(
    port: u16,
    user: &str,
    key: &str,
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> bool {
    let s = session_as(port, user).await;
    // A new session's routes take a moment: put every 50 ms for up to 2 s (a
    // refused put is refused every time). The payload names this check, so a
    // late sample of an earlier one is not taken for it.
    let tag = format!("{user} on {key} at {:?}", Instant::now()).into_bytes();
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut got = false;
    while !got && Instant::now() < deadline {
        s.put(key, tag.clone()).await.unwrap();
        let until = tokio::time::Instant::now() + Duration::from_millis(50);
        while let Ok(Ok(sample)) = tokio::time::timeout_at(until, sub.recv_async()).await {
            if sample.payload().to_bytes().as_ref() == tag.as_slice() {
                got = true;
                break;
            }
        }
    }
    let _ = s.close().await;
    got
}

/// Whether a query on `key` by `user` is answered (the queryable answers
/// every query it receives).
async fn answered(port: u16, user: &str, key: &str) -> bool {
    let s = session_as(port, user).await;
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut got = false;
    while !got && Instant::now() < deadline {
        let replies = s.get(key).timeout(Duration::from_millis(100)).await.unwrap();
        while let Ok(r) = replies.recv_async().await {
            got |= r.result().is_ok();
        }
    }
    let _ = s.close().await;
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_deployment_router_lets_only_the_sampler_plan_and_only_operators_set_goals() {
    let port = free_port();
    let mut procs = Procs::default();
    deployment_router(&mut procs, &format!("tcp/127.0.0.1:{port}"), port, &[]);
    let edge = session_as(port, "edge").await;
    let plans = edge.declare_subscriber("petrel/d1/plan").await.unwrap();
    let goals = edge.declare_subscriber("petrel/d1/goal").await.unwrap();
    assert!(
        delivered(port, "sampler", "petrel/d1/plan", &plans).await,
        "the sampler's plan was stopped"
    );
    assert!(
        !delivered(port, "relay", "petrel/d1/plan", &plans).await,
        "the relay published a plan"
    );
    assert!(
        !delivered(port, "operator", "petrel/d1/plan", &plans).await,
        "an operator published a plan"
    );
    assert!(
        delivered(port, "operator", "petrel/d1/goal", &goals).await,
        "the operator's goal was stopped"
    );
    assert!(
        !delivered(port, "sampler", "petrel/d1/goal", &goals).await,
        "the sampler set a goal"
    );
    // The operators' commands are queries (the sampler answers goal/set,
    // the edge resume): only the operator roles may ask.
    let answering = session_as(port, "projector").await;
    let mut queryables = Vec::new();
    for key in ["petrel/d1/goal/set", "petrel/d1/edge/resume"] {
        let q = answering
            .declare_queryable(key)
            .callback(|q| {
                let key = q.key_expr().clone();
                let _ = zenoh::Wait::wait(q.reply(key, "answered"));
            })
            .await
            .unwrap();
        queryables.push(q);
        assert!(
            answered(port, "operator", key).await,
            "the operator's {key} query was stopped"
        );
        for user in ["sampler", "relay", "edge"] {
            assert!(!answered(port, user, key).await, "{user} was answered on {key}");
        }
    }
    // A session without credentials is refused.
    let anon = petrel_service::open(&petrel_service::ZenohArgs::client_of(&format!("tcp/127.0.0.1:{port}"))).await;
    assert!(anon.is_err(), "a session without credentials was let in");
    let _ = edge.close().await;
}
