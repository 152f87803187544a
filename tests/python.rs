//! The Python operator tool (tools/petrel_op.py, eclipse-zenoh 1.10.2 and
//! protobuf classes generated from proto/) against a live mission.

use petrel_mission::{sim_config, MissionConfig, Services};
use petrel_service::Shutdown;
use petrel_sim::{self as sim, Pace};
use petrel_system_tests::{python, root, scenario, within};
use std::process::Command;
use std::time::Duration;

/// `petrel_op.py ARGS`: whether it succeeded, and what it printed.
fn op_result(endpoint: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(python())
        .arg(root().join("tools/petrel_op.py"))
        .args(["--connect", endpoint])
        .args(args)
        .output()
        .expect("running the Python tool");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn op(endpoint: &str, args: &[&str]) -> String {
    let (ok, text) = op_result(endpoint, args);
    assert!(ok, "petrel_op.py {args:?} failed: {text}");
    text
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_python_tool_lists_reads_status_and_sets_a_goal_on_a_live_mission() {
    let sc = scenario("static");
    let mut m = MissionConfig::new(sc, "mpc-only", 0, 0);
    m.pace = Pace::Realtime;
    let mut services = within(30, "starting", Services::new(None)).await.unwrap();
    within(30, "starting the services", services.start_all(&m))
        .await
        .unwrap();
    let session = services.session().await.unwrap();
    let (stop_sim, shutdown) = Shutdown::new();
    let flight = tokio::spawn(sim::run(session.clone(), sim_config(&m), shutdown));
    let stats = services.sampler_stats().unwrap();
    within(60, "the first plans", async {
        while stats.get("plans") < 3.0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    let ep = services.endpoint.clone();
    let (ep2, ep3, ep4) = (ep.clone(), ep.clone(), ep.clone());
    let listed = tokio::task::spawn_blocking(move || op(&ep2, &["list"])).await.unwrap();
    for svc in ["relay", "tracker", "projector", "sampler", "edge", "sim"] {
        assert!(listed.contains(svc), "{svc} not listed:\n{listed}");
    }
    let status = tokio::task::spawn_blocking(move || op(&ep3, &["status", "--json"]))
        .await
        .unwrap();
    let sampler: serde_json::Value = status
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["service"] == "sampler")
        .unwrap_or_else(|| panic!("no sampler status:\n{status}"));
    assert!(sampler["stats"]["plans"].as_f64().unwrap() >= 3.0, "{sampler}");
    let answer = tokio::task::spawn_blocking(move || op(&ep4, &["goal", "5.5", "4.5"]))
        .await
        .unwrap();
    assert!(answer.contains("accepted goal [5.5, 4.5]"), "{answer}");
    // A goal outside the workspace: refused, the reason printed, exit 1.
    let ep5 = ep.clone();
    let (ok, refusal) = tokio::task::spawn_blocking(move || op_result(&ep5, &["goal", "--", "-100", "4.5"]))
        .await
        .unwrap();
    assert!(!ok && refusal.contains("outside the workspace"), "{refusal}");
    let got = within(10, "the sampler taking the Python tool's goal", async {
        loop {
            let all = petrel_ctl::statuses(&session, "d1", Duration::from_secs(1))
                .await
                .unwrap();
            if let Some(s) = all
                .iter()
                .find(|s| s.service == "sampler" && s.message.contains("[5.5, 4.5]"))
            {
                return s.message.clone();
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
    assert!(got.contains("goal"));
    stop_sim.trigger();
    let _ = tokio::time::timeout(Duration::from_secs(30), flight).await;
    within(30, "stopping", services.shutdown()).await.unwrap();
}

/// Runs `tests/mavlink_peer.py ARGS` (pymavlink) and returns its JSON line.
fn mavlink_peer(args: &[&str]) -> std::process::Child {
    Command::new(python())
        .arg(root().join("tests/mavlink_peer.py"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("running tests/mavlink_peer.py")
}

fn peer_result(child: std::process::Child) -> serde_json::Value {
    let out = child.wait_with_output().expect("mavlink_peer.py ran");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "pymavlink check failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

#[test]
fn pymavlink_finds_the_vehicle_stand_in_behaving_as_px4() {
    let port = petrel_system_tests::free_port();
    let peer = mavlink_peer(&["vehicle", &port.to_string(), "3", "4", "-2"]);
    let mut procs = petrel_system_tests::Procs::default();
    procs.spawn(
        "petrel-vehicle-sim",
        Command::new(petrel_system_tests::bin("petrel-vehicle-sim")).args([
            "--connect",
            &format!("127.0.0.1:{port}"),
            "--start-ned",
            "3,4,-2",
        ]),
    );
    let r = peer_result(peer);
    // MAV_RESULT_TEMPORARILY_REJECTED without a stream and on the wrong mask or frame.
    for k in ["offboard_without_stream", "offboard_wrong_mask", "offboard_wrong_frame"] {
        assert_eq!(r[k], 1, "{k}: {r}");
    }
    let hold = r["hold_after_s"].as_f64().unwrap();
    assert!((0.9..2.2).contains(&hold), "hold {hold} s after the setpoints stopped");
}

#[test]
fn pymavlink_reads_the_edges_setpoints_as_px4_offboard_wants_them() {
    let mavlink_port = petrel_system_tests::free_port();
    let peer = mavlink_peer(&["edge", &mavlink_port.to_string()]);
    let zport = petrel_system_tests::free_port();
    let mut procs = petrel_system_tests::Procs::default();
    procs.spawn(
        "petrel-router",
        Command::new(petrel_system_tests::bin("petrel-router")).args(["--listen", &format!("tcp/127.0.0.1:{zport}")]),
    );
    petrel_system_tests::wait_for_port(zport, "petrel-router");
    procs.spawn(
        "petrel-edge",
        Command::new(petrel_system_tests::bin("petrel-edge"))
            .current_dir(root())
            .args([
                "--scenario",
                "scenarios/dynamic-1.toml",
                "--vehicle",
                &format!("mavlink:udpout:127.0.0.1:{mavlink_port}"),
                "--arm",
                "-m",
                "client",
                "-e",
                &format!("tcp/127.0.0.1:{zport}"),
            ]),
    );
    let r = peer_result(peer);
    let after = r["offboard_after_s"].as_f64().unwrap();
    assert!(
        (1.0..3.0).contains(&after),
        "offboard asked {after} s after the first setpoint"
    );
    // No plan: the edge hovers, a zero horizontal velocity.
    let sp = r["last_setpoint"].as_array().unwrap();
    assert!(
        sp[0].as_f64().unwrap().abs() < 1e-6 && sp[1].as_f64().unwrap().abs() < 1e-6,
        "{r}"
    );
}
