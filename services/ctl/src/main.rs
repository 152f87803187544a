//! Operator tools over zenoh.
use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use petrel_ctl as ctl;
use petrel_msgs::keys;
use petrel_service::{init_tracing, open, Shutdown, ZenohArgs};
use std::time::Duration;

/// Petrel operator tools: list the live services, read a drone's state,
/// plan and status, set a goal, follow any key. Every message is protobuf
/// (proto/petrel/v1/petrel.proto), so any zenoh client can do the same.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// The drone id.
    #[arg(long, global = true, default_value = "d1")]
    drone: String,
    /// Seconds to wait for answers.
    #[arg(long, global = true, default_value_t = 2.0)]
    timeout: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Every live service (liveliness tokens petrel/alive/<service>/<id>).
    List,
    /// Every service's status and statistics (petrel/<d>/status/**, the projectors').
    Status {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// The next state estimate.
    State,
    /// The next plan.
    Plan,
    /// Sets the goal X Y [Z] by asking the sampler (petrel/<d>/goal/set):
    /// prints its answer, or fails with the reason it refused (outside the
    /// workspace, the wrong dimension, not finite).
    Goal {
        #[arg(num_args = 2..=3, allow_negative_numbers = true, required = true)]
        position: Vec<f64>,
    },
    /// Resumes an edge whose vehicle link stopped on a lost autopilot
    /// heartbeat (petrel/<d>/edge/resume): prints its answer, or fails with
    /// the reason it refused (the heartbeat still missing, no vehicle).
    Resume,
    /// Makes a certificate authority and one certificate per role for TLS
    /// with mutual authentication (no bus needed): DIR/ca.pem, ca.key and
    /// <role>.pem, <role>.key, each role's name its common name (the
    /// router's access control keys on it). Keep ca.key offline.
    Certs {
        /// Where to write them.
        #[arg(long)]
        out: std::path::PathBuf,
        /// The roles [default: router relay tracker projector sampler edge sim operator].
        #[arg(long, value_delimiter = ',')]
        names: Vec<String>,
        /// Host names and addresses every certificate is valid for (besides its role's name).
        #[arg(long, value_delimiter = ',', default_value = "localhost,127.0.0.1")]
        hosts: Vec<String>,
        /// Replace an existing CA and its certificates.
        #[arg(long)]
        force: bool,
    },
    /// Prints every message on KEY (e.g. petrel/d1/cmd, petrel/d1/**).
    Follow {
        key: String,
        /// Stop after this many messages (0: until Ctrl-C).
        #[arg(long, default_value_t = 0)]
        count: usize,
    },
}

fn main() -> Result<()> {
    let a = Args::parse();
    if !keys::valid_drone_id(&a.drone) {
        bail!("drone id `{}` is not one key chunk", a.drone);
    }
    if let Cmd::Certs {
        out,
        names,
        hosts,
        force,
    } = &a.cmd
    {
        let names: Vec<String> = if names.is_empty() {
            ctl::certs::ROLES.iter().map(|s| s.to_string()).collect()
        } else {
            names.clone()
        };
        let files = ctl::certs::make(out, &names, hosts, *force)?;
        println!(
            "wrote {} files into {}: ca.pem, ca.key (keep it offline), {}",
            files.len(),
            out.display(),
            names.join(", ")
        );
        return Ok(());
    }
    init_tracing();
    let timeout = Duration::from_secs_f64(a.timeout.max(0.01));
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async {
        let session = open(&a.zenoh).await?;
        let d = &a.drone;
        let result = match a.cmd {
            Cmd::List => {
                let live = petrel_service::alive(&session, timeout).await?;
                if live.is_empty() {
                    println!("no live services");
                }
                for (svc, id) in live {
                    println!("{svc:<10} {id}");
                }
                Ok(())
            }
            Cmd::Status { json } => {
                let all = ctl::statuses(&session, d, timeout).await?;
                if all.is_empty() {
                    println!("no status answers for drone {d}");
                }
                for s in all {
                    if json {
                        let stats: serde_json::Map<String, serde_json::Value> =
                            s.stats.iter().map(|(k, v)| (k.clone(), serde_json::json!(v))).collect();
                        println!(
                            "{}",
                            serde_json::json!({"service": s.service, "state": s.state, "message": s.message, "stats": stats})
                        );
                    } else {
                        let mut stats: Vec<_> = s.stats.iter().collect();
                        stats.sort_by(|a, b| a.0.cmp(b.0));
                        let stats: Vec<String> = stats.iter().map(|(k, v)| format!("{k}={v}")).collect();
                        println!("{:<10} {:<10} {}  [{}]", s.service, s.state, s.message, stats.join(" "));
                    }
                }
                Ok(())
            }
            Cmd::State | Cmd::Plan => {
                let key = if matches!(a.cmd, Cmd::State) { keys::state(d) } else { keys::plan(d) };
                match ctl::next_on(&session, &key, timeout).await? {
                    Some(text) => {
                        println!("{text}");
                        Ok(())
                    }
                    None => Err(anyhow::anyhow!("nothing on {key} within {:.1} s", timeout.as_secs_f64())),
                }
            }
            Cmd::Goal { position } => ctl::set_goal(&session, d, &position, timeout)
                .await
                .map(|a| println!("sampler of {d}: {a}")),
            Cmd::Resume => ctl::resume(&session, d, timeout).await.map(|a| println!("edge of {d}: {a}")),
            Cmd::Follow { key, count } => ctl::follow(&session, &key, count, &Shutdown::on_signals()).await,
            Cmd::Certs { .. } => unreachable!("made before the session opens"),
        };
        let _ = session.close().await;
        result
    })
}
