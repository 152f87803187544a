//! Recordings (`petrel record`, `petrel run --record`, `petrel replay`):
//! what is sent on the bus is in the MCAP file, every channel's schema
//! decodes every message when read back by Python's `mcap` and
//! `mcap-protobuf-support` (tests/mcap_check.py, which knows nothing of
//! Petrel's Rust code), and a replay publishes the same bytes again at the
//! recorded pace.

use petrel_mission::{fly_recorded, MissionConfig, Services};
use petrel_msgs::{keys, pb};
use petrel_recorder::{replay, RecordConfig, Recorder, ReplayConfig};
use petrel_service::Shutdown;
use petrel_system_tests::{python, root, scenario, within};
use prost::Message;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Session;

/// A message on the bus: its key and payload.
type Sent = (String, Vec<u8>);

/// tests/mcap_check.py's report of `file`.
fn read_back(file: &Path) -> Value {
    let out = Command::new(python())
        .arg(root().join("tests/mcap_check.py"))
        .arg(file)
        .output()
        .expect("running tests/mcap_check.py");
    assert!(
        out.status.success(),
        "mcap_check.py failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("mcap_check.py prints JSON")
}

fn header(seq: u64) -> Option<pb::Header> {
    Some(petrel_msgs::header("r1", seq, seq as f64 * 0.05))
}

fn trajectory(x: f64) -> pb::Trajectory {
    pb::Trajectory {
        dim: 2,
        horizon: 2,
        dt: 0.1,
        positions: vec![x, 0.0, x + 0.1, 0.0, x + 0.2, 0.1],
        controls: vec![1.0, 0.0, 1.0, 1.0],
    }
}

/// What the test publishes: (key, payload) in order, on drone `r1`, every
/// type of the design's table, messages that are not their key's type and
/// a key outside the table.
fn messages() -> Vec<Sent> {
    let d = "r1";
    let mut out = Vec::new();
    for i in 0..40u64 {
        let x = i as f64 * 0.1;
        out.push((
            keys::state_raw(d),
            pb::DroneState {
                header: header(i),
                position: vec![x, 1.0],
                velocity: vec![1.0, 0.0],
            }
            .encode_to_vec(),
        ));
        if i % 2 == 0 {
            out.push((
                keys::state(d),
                pb::StateEstimate {
                    header: header(i),
                    position: vec![x, 1.0],
                    velocity: vec![1.0, 0.0],
                    age_s: 0.01,
                }
                .encode_to_vec(),
            ));
            out.push((
                keys::detections(d),
                pb::Detections {
                    header: header(i),
                    detections: vec![pb::Detection {
                        id: 3,
                        position: vec![5.0, 5.0],
                        radius: 0.5,
                    }],
                }
                .encode_to_vec(),
            ));
            out.push((
                keys::obstacles(d),
                pb::ObstacleForecast {
                    header: header(i),
                    dim: 2,
                    horizon: 2,
                    dt: 0.1,
                    // The second obstacle is dropped half way: the scene deletes it.
                    obstacles: [(1u32, 5.0), (2, 7.0)]
                        .into_iter()
                        .filter(|&(id, _)| id == 1 || i < 20)
                        .map(|(id, y)| pb::PredictedObstacle {
                            id,
                            radius: 0.5,
                            centers: vec![5.0, y, 5.0, y + 0.1, 5.0, y + 0.2],
                            sigma: vec![0.01, 0.02, 0.03],
                        })
                        .collect(),
                }
                .encode_to_vec(),
            ));
        }
        if i % 3 == 0 {
            out.push((
                keys::plan(d),
                pb::Plan {
                    header: header(i),
                    trajectory: Some(trajectory(x)),
                    safe: i % 9 != 0,
                    planning_ms: 12.0,
                    planner: "petrel".into(),
                    candidates: (0..4).map(|k| trajectory(x + k as f64 * 0.01)).collect(),
                    ..Default::default()
                }
                .encode_to_vec(),
            ));
        }
        out.push((
            keys::cmd(d),
            pb::VelocityCommand {
                header: header(i),
                velocity: vec![1.0, 0.0],
                hover: false,
                reason: String::new(),
            }
            .encode_to_vec(),
        ));
        if i == 5 {
            out.push((
                keys::goal(d),
                pb::Goal {
                    header: header(i),
                    position: vec![9.0, 5.0],
                }
                .encode_to_vec(),
            ));
            // Not a Plan (a truncated varint), and a key outside the table.
            out.push((keys::plan(d), vec![0x08, 0xff, 0xff]));
            out.push(("petrel/r1/notes".into(), b"free text".to_vec()));
        }
    }
    out
}

/// Publishes `msgs`, one every 10 ms, once every key has a matching
/// subscriber.
async fn publish(session: &Session, msgs: &[Sent]) {
    let mut publishers = BTreeMap::new();
    for (key, _) in msgs {
        if !publishers.contains_key(key) {
            publishers.insert(key.clone(), session.declare_publisher(key.clone()).await.unwrap());
        }
    }
    within(10, "the recorder's subscriber reaching every publisher", async {
        for p in publishers.values() {
            while !p.matching_status().await.unwrap().matching() {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    })
    .await;
    for (key, payload) in msgs {
        publishers[key].put(payload.clone()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn counts(msgs: &[Sent]) -> BTreeMap<String, u64> {
    let mut c = BTreeMap::new();
    for (k, _) in msgs {
        *c.entry(k.clone()).or_insert(0) += 1;
    }
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_recording_holds_what_was_sent_python_decodes_it_and_a_replay_sends_it_again() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bus.mcap");
    let services = within(30, "the router", Services::new(None)).await.unwrap();
    let rec_session = services.session().await.unwrap();
    let recorder = Recorder::start(&rec_session, &file, RecordConfig::default())
        .await
        .unwrap();
    let sender = services.session().await.unwrap();
    let sent = messages();
    within(60, "publishing", publish(&sender, &sent)).await;
    // The recorder's queue is drained by `finish`; what is still on the
    // wire needs the router's hop first.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let summary = within(30, "finishing the recording", recorder.finish()).await.unwrap();

    let mut expected = counts(&sent);
    assert_eq!(summary.raw, 2, "{summary:?}");
    for (topic, n) in &expected {
        assert_eq!(summary.messages.get(topic), Some(n), "{topic}: {summary:?}");
    }

    // Read back by Python: every message of every channel with a schema
    // decodes as that schema's type; the counts are what was sent.
    let report = tokio::task::spawn_blocking({
        let file = file.clone();
        move || read_back(&file)
    })
    .await
    .unwrap();
    let topics = report["topics"].as_object().unwrap();
    // The malformed plan and the unknown key are on schema-less channels.
    *expected.get_mut("petrel/r1/plan").unwrap() -= 1;
    expected.remove("petrel/r1/notes");
    for (topic, n) in &expected {
        let t = &topics[topic.as_str()];
        assert_eq!(t["count"].as_u64(), Some(*n), "{topic}: {t}");
        assert_eq!(t["decoded"], t["count"], "{topic}: {t}");
        assert_eq!(t["encoding"], "protobuf", "{topic}: {t}");
        assert_eq!(t["drones"], serde_json::json!(["r1"]), "{topic}: {t}");
    }
    let schema = |t: &str| topics[t]["schema"].as_str().unwrap().to_string();
    assert_eq!(schema("petrel/r1/plan"), "petrel.v1.Plan");
    assert_eq!(schema("petrel/r1/state/raw"), "petrel.v1.DroneState");
    assert_eq!(schema("petrel/r1/obstacles"), "petrel.v1.ObstacleForecast");
    for raw in ["petrel/r1/plan (raw)", "petrel/r1/notes (raw)"] {
        let t = &topics[raw];
        assert_eq!(
            (t["count"].as_u64(), t["decoded"].as_u64()),
            (Some(1), Some(0)),
            "{raw}: {t}"
        );
        assert_eq!(t["encoding"], petrel_recorder::RAW_ENCODING);
        assert!(t["metadata"]["petrel.raw"].as_str().is_some(), "{raw}: {t}");
    }
    // The scene: drawn from the messages, decoded as foxglove's types.
    for (topic, ty, n) in [
        ("/foxglove/r1/obstacles", "foxglove.SceneUpdate", 20),
        ("/foxglove/r1/drone", "foxglove.SceneUpdate", 40),
        // 14 plans and the goal.
        ("/foxglove/r1/plan", "foxglove.SceneUpdate", 15),
    ] {
        let t = &topics[topic];
        assert_eq!(t["schema"], ty, "{topic}: {t}");
        assert_eq!(t["count"].as_u64(), Some(n), "{topic}: {t}");
        assert_eq!(t["decoded"], t["count"], "{topic}: {t}");
    }
    let path = &topics["/foxglove/r1/path"];
    assert_eq!(path["schema"], "foxglove.PosesInFrame");
    assert!(path["count"].as_u64().unwrap() >= 2, "{path}");
    assert_eq!(path["decoded"], path["count"]);
    // The file's summary agrees with the messages in it.
    for (topic, t) in topics {
        assert_eq!(report["summary_counts"][topic], t["count"], "{topic}");
    }

    // Replay onto the bus: the same bytes on the same keys, none of the
    // derived channels, at the recorded pace.
    let got: Arc<Mutex<Vec<Sent>>> = Arc::default();
    let listener = services.session().await.unwrap();
    let sink = got.clone();
    let _sub = listener
        .declare_subscriber("**")
        .callback(move |s| {
            sink.lock()
                .unwrap()
                .push((s.key_expr().to_string(), s.payload().to_bytes().into_owned()))
        })
        .await
        .unwrap();
    let player = services.session().await.unwrap();
    // The listener's subscription reaches the router before the first put.
    let probe = player.declare_publisher("petrel/r1/state/raw").await.unwrap();
    within(10, "the listener's subscriber", async {
        while !probe.matching_status().await.unwrap().matching() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    let started = Instant::now();
    let (_stop, shutdown) = Shutdown::new();
    let played = within(
        60,
        "the replay",
        replay(&player, &file, &ReplayConfig::default(), shutdown, |_, _| {}),
    )
    .await
    .unwrap();
    let took = started.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!played.interrupted);
    assert!(played.skipped > 0, "the derived channels are not replayed: {played:?}");
    assert!(
        took >= 0.9 * summary.span_s && summary.span_s > 1.0,
        "replayed {:.2} s of recording in {took:.2} s",
        summary.span_s
    );
    let got = got.lock().unwrap().clone();
    assert_eq!(counts(&got), counts(&sent), "replayed keys and counts");
    assert_eq!(got, sent, "the same bytes in the same order");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn petrel_run_record_writes_a_mission_that_python_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("mission.mcap");
    let mut m = MissionConfig::new(scenario("dynamic-1"), "mpc-only", 0, 0);
    m.record = Some(file.clone());
    let flight = within(120, "the recorded mission", fly_recorded(&m)).await.unwrap();
    let (r, recording) = (flight.result, flight.recording);
    assert!(r.summary.goal_reached && !r.summary.collision);
    let recording = recording.expect("a recording was asked for");
    assert_eq!(
        recording.raw, 0,
        "every message of a mission is its key's type: {recording:?}"
    );
    let report = tokio::task::spawn_blocking(move || read_back(&file)).await.unwrap();
    let topics = report["topics"].as_object().unwrap();
    for (topic, n) in &recording.messages {
        let t = &topics[topic.as_str()];
        assert_eq!(t["count"].as_u64(), Some(*n), "{topic}: {t}");
        assert_eq!(t["decoded"], t["count"], "{topic}: {t}");
    }
    assert_eq!(topics.len(), recording.messages.len());
    let steps = r.summary.steps as u64;
    let n = |t: &str| topics.get(t).and_then(|t| t["count"].as_u64()).unwrap_or(0);
    // Lockstep: a raw state per step, and a command answering each.
    assert!(
        n("petrel/d1/state/raw") >= steps,
        "{} raw states, {steps} steps",
        n("petrel/d1/state/raw")
    );
    assert!(
        n("petrel/d1/cmd") >= steps,
        "{} commands, {steps} steps",
        n("petrel/d1/cmd")
    );
    assert!(
        n("petrel/d1/plan") >= steps / 2,
        "{} plans, {steps} steps",
        n("petrel/d1/plan")
    );
    for t in [
        "petrel/d1/state",
        "petrel/d1/obstacles",
        "petrel/d1/obstacles/detections",
        // The simulator sets the goal by the sampler's query (not a
        // publication), and the sampler publishes the goal it took.
        "petrel/d1/goal/active",
        "/foxglove/d1/obstacles",
        "/foxglove/d1/plan",
        "/foxglove/d1/drone",
        "/foxglove/d1/path",
    ] {
        assert!(n(t) > 0, "no messages on {t}: {:?}", topics.keys().collect::<Vec<_>>());
    }
}
