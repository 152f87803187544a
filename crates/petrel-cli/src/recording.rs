//! `petrel record` and `petrel replay`: the bus into an MCAP file that
//! Foxglove opens, and back onto the bus at the recorded pace.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use petrel_core::scenario::Scenario;
use petrel_recorder::scene::SceneConfig;
use petrel_recorder::{replay, RecordConfig, RecordSummary, Recorder, ReplayConfig};
use petrel_service::{open, Shutdown, ZenohArgs};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Args)]
pub struct RecordArgs {
    /// The MCAP file to write (replaced if it exists).
    #[arg(long, short)]
    out: PathBuf,
    /// The key expression recorded.
    #[arg(long, short, default_value = "petrel/**")]
    keys: String,
    /// Take the drone's radius and the safety margin that the scene draws
    /// (keep-out spheres) from this scenario [default: 0.2 m and 0.2 m, the
    /// public scenarios'].
    #[arg(long, short)]
    scenario: Option<PathBuf>,
    /// Stop after this many seconds [default: at Ctrl-C or SIGTERM].
    #[arg(long)]
    duration: Option<f64>,
    /// Leave out the foxglove SceneUpdate/PosesInFrame channels.
    #[arg(long)]
    no_scene: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(Args)]
pub struct ReplayArgs {
    /// The MCAP file (written by `petrel record` or `petrel run --record`).
    file: PathBuf,
    /// Only the topics this key expression includes are published.
    #[arg(long, short, default_value = "petrel/**")]
    keys: String,
    /// Playback speed: 1 is the recorded pace, 2 twice as fast.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Prints what a recording holds, one line per topic.
pub fn print_summary(s: &RecordSummary) {
    println!(
        "recorded {} bus messages ({} kept raw) over {:.1} s into {} ({:.1} MB)",
        s.bus_messages(),
        s.raw,
        s.span_s,
        s.path.display(),
        s.bytes as f64 / 1e6
    );
    for (topic, n) in &s.messages {
        println!("  {n:>7}  {topic}");
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("while starting the async runtime")
}

pub fn record(a: RecordArgs) -> Result<()> {
    let scene = match (&a.scenario, a.no_scene) {
        (_, true) => None,
        (Some(p), false) => {
            let sc = Scenario::load(p)?;
            Some(SceneConfig {
                robot_radius: sc.robot.radius,
                safety_margin: sc.safety.margin,
                ..SceneConfig::default()
            })
        }
        (None, false) => Some(SceneConfig::default()),
    };
    let duration = match a.duration {
        None => None,
        Some(d) => Some(
            Duration::try_from_secs_f64(d)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or_else(|| crate::InputError(format!("--duration must be positive seconds, got {d}")))?,
        ),
    };
    petrel_service::init_tracing();
    runtime()?.block_on(async {
        let session = open(&a.zenoh).await?;
        let config = RecordConfig {
            keys: a.keys.clone(),
            scene,
        };
        let recorder = Recorder::start(&session, &a.out, config)
            .await
            .map_err(|e| crate::InputError(format!("{e:#}")))?;
        let stop = Shutdown::on_signals();
        let bar = ProgressBar::new_spinner();
        bar.set_style(ProgressStyle::with_template("{spinner} recording {msg} [{elapsed}]").expect("a valid template"));
        bar.set_message(format!("{} into {}", a.keys, a.out.display()));
        bar.enable_steady_tick(Duration::from_millis(250));
        match duration {
            Some(d) => {
                tokio::select! {
                    _ = tokio::time::sleep(d) => {}
                    _ = stop.wait() => {}
                }
            }
            None => stop.wait().await,
        }
        bar.finish_and_clear();
        let s = recorder.finish().await?;
        let _ = session.close().await;
        print_summary(&s);
        Ok(())
    })
}

pub fn replay_cmd(a: ReplayArgs) -> Result<()> {
    if !(a.speed > 0.0 && a.speed.is_finite()) {
        return Err(crate::InputError(format!("--speed must be a positive number, got {}", a.speed)).into());
    }
    if !a.file.exists() {
        return Err(crate::InputError(format!("{} does not exist", a.file.display())).into());
    }
    petrel_service::init_tracing();
    runtime()?.block_on(async {
        let session = open(&a.zenoh).await?;
        let config = ReplayConfig {
            keys: a.keys.clone(),
            speed: a.speed,
        };
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template("replaying {bar:30} {pos}/{len} messages [{elapsed} of ~{duration}]")
                .expect("a valid template"),
        );
        let s = replay(&session, &a.file, &config, Shutdown::on_signals(), |done, total| {
            bar.set_length(total);
            bar.set_position(done);
        })
        .await?;
        bar.finish_and_clear();
        let _ = session.close().await;
        let n: u64 = s.published.values().sum();
        println!(
            "replayed {n} messages over {:.1} s of recording{} ({} left out: derived channels or outside {})",
            s.span_s,
            if s.interrupted { ", stopped before the end" } else { "" },
            s.skipped,
            a.keys
        );
        for (topic, n) in &s.published {
            println!("  {n:>7}  {topic}");
        }
        Ok(())
    })
}
