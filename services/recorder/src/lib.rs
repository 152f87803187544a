//! Recordings of the bus (`petrel record`, `petrel run --record`, `petrel
//! replay`): every publication under a key expression into an MCAP file,
//! one channel per key, and replay at the recorded pace.
//!
//! - A key of the design's table (`petrel/<d>/plan`, …) becomes a channel
//!   with message encoding `protobuf` whose schema is the message's full
//!   name (`petrel.v1.Plan`) with `petrel.proto`'s FileDescriptorSet
//!   ([`petrel_msgs::FILE_DESCRIPTOR_SET`]) as its data, so any protobuf
//!   reader decodes it. A message that does not decode as its key's type,
//!   and any key outside the table, is kept as it came on a channel of the
//!   same topic with no schema (encoding `application/octet-stream`,
//!   metadata `petrel.raw` = why): a recording loses nothing.
//! - Derived channels (topics under `/foxglove/`, see [`scene`]) draw the
//!   mission in Foxglove's 3D panel with no setup.
//! - Log time is the recorder's wall clock when the message arrived (ns
//!   since the Unix epoch); publish time is the message header's `stamp_us`
//!   when it has one.
//! - Queries are not publications: a zenoh subscriber does not see the
//!   projection requests and replies or the status queries, so they are not
//!   in a recording.
//!
//! Chunks are uncompressed (the `mcap` crate without its C compression
//! libraries): about 0.25 MB per second of a 2D mission flown by `petrel`.

pub mod scene;

use anyhow::{anyhow, bail, Context, Result};
use petrel_msgs::keys::{parse_drone_key, DroneKey};
use petrel_msgs::pb;
use petrel_service::Shutdown;
use prost::Message;
use scene::{Derived, Scene, SceneConfig};
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use zenoh::key_expr::KeyExpr;
use zenoh::Session;

/// The message encoding of a channel whose bytes are kept as they came.
pub const RAW_ENCODING: &str = "application/octet-stream";
/// The prefix of the derived channels' topics (not bus keys: never replayed).
pub const DERIVED_PREFIX: &str = "/foxglove/";

/// What to record.
#[derive(Clone, Debug)]
pub struct RecordConfig {
    /// The key expression subscribed to.
    pub keys: String,
    /// The Foxglove scene; `None` records the bus only.
    pub scene: Option<SceneConfig>,
}

impl Default for RecordConfig {
    fn default() -> Self {
        RecordConfig {
            keys: "petrel/**".into(),
            scene: Some(SceneConfig::default()),
        }
    }
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordSummary {
    pub path: PathBuf,
    /// Messages per topic, the derived channels included.
    pub messages: BTreeMap<String, u64>,
    /// Messages kept raw: not their key's type, or a key outside the table.
    pub raw: u64,
    pub bytes: u64,
    /// From the first message's log time to the last one's (s).
    pub span_s: f64,
}

impl RecordSummary {
    /// Messages that came from the bus (the derived channels left out).
    pub fn bus_messages(&self) -> u64 {
        self.messages
            .iter()
            .filter(|(t, _)| !t.starts_with(DERIVED_PREFIX))
            .map(|(_, n)| n)
            .sum()
    }
}

/// The message type of a key of the design's table, by its schema name.
fn schema_name(kind: DroneKey) -> Option<&'static str> {
    Some(match kind {
        DroneKey::StateRaw => "petrel.v1.DroneState",
        DroneKey::State => "petrel.v1.StateEstimate",
        DroneKey::Detections => "petrel.v1.Detections",
        DroneKey::Obstacles => "petrel.v1.ObstacleForecast",
        DroneKey::Goal | DroneKey::GoalActive => "petrel.v1.Goal",
        DroneKey::Plan => "petrel.v1.Plan",
        DroneKey::Cmd => "petrel.v1.VelocityCommand",
        // Queryables: nothing is published on them.
        DroneKey::GoalSet | DroneKey::EdgeResume | DroneKey::Status => return None,
    })
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

struct Arrival {
    key: String,
    payload: Vec<u8>,
    log_ns: u64,
}

/// Decodes `payload` as the message of `kind` and checks it is one: the
/// header's stamp (publish time), and what the scene draws of it.
fn decoded(
    kind: DroneKey,
    drone: &str,
    payload: &[u8],
    log_ns: u64,
    scene: Option<&mut Scene>,
) -> Result<(Option<u64>, Vec<Derived>), prost::DecodeError> {
    fn stamp(h: &Option<pb::Header>) -> Option<u64> {
        h.as_ref()
            .and_then(|h| u64::try_from(h.stamp_us).ok())
            .filter(|&us| us > 0)
            .map(|us| us * 1000)
    }
    macro_rules! as_type {
        ($t:ty, $draw:ident) => {{
            let m = <$t>::decode(payload)?;
            let derived = match scene {
                Some(s) => s.$draw(drone, &m, log_ns),
                None => Vec::new(),
            };
            Ok((stamp(&m.header), derived))
        }};
        ($t:ty) => {{
            let m = <$t>::decode(payload)?;
            Ok((stamp(&m.header), Vec::new()))
        }};
    }
    match kind {
        DroneKey::StateRaw => as_type!(pb::DroneState, state),
        DroneKey::State => as_type!(pb::StateEstimate),
        DroneKey::Detections => as_type!(pb::Detections),
        DroneKey::Obstacles => as_type!(pb::ObstacleForecast, obstacles),
        // The goal drawn is the one the sampler took (an operator's put or
        // query) as well as one put on the bus.
        DroneKey::Goal | DroneKey::GoalActive => as_type!(pb::Goal, goal),
        DroneKey::Plan => as_type!(pb::Plan, plan),
        DroneKey::Cmd => as_type!(pb::VelocityCommand),
        DroneKey::GoalSet | DroneKey::EdgeResume | DroneKey::Status => Ok((None, Vec::new())),
    }
}

/// The file's writer, on its own thread: the subscriber's callback only
/// queues what arrives, so a slow disk never holds the bus up. What the
/// recording holds (counts, span) is the MCAP writer's own summary.
struct FileWriter {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<std::fs::File>>,
    /// Schema ids by name (the writer would hash each schema's data again
    /// on every message to find its id).
    schemas: HashMap<String, u16>,
    channels: HashMap<(String, String), u16>,
    sequence: HashMap<u16, u32>,
    scene: Option<Scene>,
}

/// The metadata key naming why a channel's messages are kept raw.
const RAW_REASON: &str = "petrel.raw";

impl FileWriter {
    fn create(path: &Path, scene: Option<SceneConfig>) -> Result<FileWriter> {
        let file =
            std::fs::File::create(path).with_context(|| format!("cannot create the recording {}", path.display()))?;
        let mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("petrel-recorder ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .with_context(|| format!("cannot start the MCAP file {}", path.display()))?;
        Ok(FileWriter {
            path: path.to_path_buf(),
            mcap,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
            scene: scene.map(Scene::new),
        })
    }

    fn schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> Result<u16> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let id = self.mcap.add_schema(name, encoding, data)?;
        self.schemas.insert(name.to_string(), id);
        Ok(id)
    }

    fn channel(&mut self, topic: &str, schema: u16, encoding: &str, raw_reason: Option<&str>) -> Result<u16> {
        let id_key = (topic.to_string(), raw_reason.unwrap_or("").to_string());
        if let Some(&id) = self.channels.get(&id_key) {
            return Ok(id);
        }
        let mut metadata = BTreeMap::new();
        if let Some(r) = raw_reason {
            metadata.insert(RAW_REASON.to_string(), r.to_string());
        }
        let id = self.mcap.add_channel(schema, topic, encoding, &metadata)?;
        self.channels.insert(id_key, id);
        Ok(id)
    }

    fn write(&mut self, channel: u16, log_ns: u64, publish_ns: u64, data: &[u8]) -> Result<()> {
        let seq = self.sequence.entry(channel).or_insert(0);
        *seq += 1;
        self.mcap.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: *seq,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            data,
        )?;
        Ok(())
    }

    fn raw(&mut self, a: &Arrival, why: &str) -> Result<()> {
        let ch = self.channel(&a.key, 0, RAW_ENCODING, Some(why))?;
        self.write(ch, a.log_ns, a.log_ns, &a.payload)
    }

    fn arrival(&mut self, a: Arrival) -> Result<()> {
        let typed = parse_drone_key(&a.key).and_then(|(kind, d)| Some((kind, d, schema_name(kind)?)));
        let Some((kind, drone, name)) = typed else {
            return self.raw(&a, "not a key of petrel's table");
        };
        match decoded(kind, &drone, &a.payload, a.log_ns, self.scene.as_mut()) {
            Ok((stamp, derived)) => {
                let schema = self.schema(name, "protobuf", petrel_msgs::FILE_DESCRIPTOR_SET)?;
                let ch = self.channel(&a.key, schema, "protobuf", None)?;
                self.write(ch, a.log_ns, stamp.unwrap_or(a.log_ns), &a.payload)?;
                for d in derived {
                    let s = d.kind.schema();
                    let schema = self.schema(&s.name, &s.encoding, &s.data)?;
                    let ch = self.channel(&d.topic, schema, "protobuf", None)?;
                    self.write(ch, a.log_ns, a.log_ns, &d.data)?;
                }
                Ok(())
            }
            Err(e) => {
                tracing::warn!("{}: not a {name} ({e}): recorded raw", a.key);
                self.raw(&a, &format!("not a {name}"))
            }
        }
    }

    fn finish(mut self) -> Result<RecordSummary> {
        let written = self.mcap.finish().context("while finishing the MCAP file")?;
        drop(self.mcap);
        let mut s = RecordSummary {
            bytes: std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0),
            path: self.path,
            ..Default::default()
        };
        if let Some(stats) = &written.stats {
            s.span_s = stats.message_end_time.saturating_sub(stats.message_start_time) as f64 * 1e-9;
            for (id, n) in &stats.channel_message_counts {
                let Some(ch) = written.channels.get(id) else { continue };
                *s.messages.entry(ch.topic.clone()).or_insert(0) += n;
                if ch.metadata.contains_key(RAW_REASON) {
                    s.raw += n;
                }
            }
        }
        Ok(s)
    }
}

/// A recording in progress: a subscriber on the keys and the file's writer thread.
pub struct Recorder {
    subscriber: zenoh::pubsub::Subscriber<()>,
    queue: mpsc::Sender<Arrival>,
    writer: std::thread::JoinHandle<Result<RecordSummary>>,
}

impl Recorder {
    /// Creates `out` and records every publication on `config.keys` from now
    /// on (the subscriber is declared when this returns).
    pub async fn start(session: &Session, out: &Path, config: RecordConfig) -> Result<Recorder> {
        let keys = KeyExpr::try_from(config.keys.clone())
            .map_err(|e| anyhow!("--keys `{}` is not a key expression: {e}", config.keys))?;
        let mut file = FileWriter::create(out, config.scene)?;
        let (queue, arrivals) = mpsc::channel::<Arrival>();
        let writer = std::thread::Builder::new()
            .name("petrel-recorder".into())
            .spawn(move || {
                for a in arrivals {
                    file.arrival(a)?;
                }
                file.finish()
            })
            .context("while starting the recorder's writer thread")?;
        let tx = queue.clone();
        let subscriber = session
            .declare_subscriber(keys)
            .callback(move |sample| {
                let _ = tx.send(Arrival {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    log_ns: wall_ns(),
                });
            })
            .await
            .map_err(|e| anyhow!("cannot subscribe to {}: {e}", config.keys))?;
        Ok(Recorder {
            subscriber,
            queue,
            writer,
        })
    }

    /// Stops subscribing, writes what is queued and the file's summary.
    pub async fn finish(self) -> Result<RecordSummary> {
        let Recorder {
            subscriber,
            queue,
            writer,
        } = self;
        subscriber
            .undeclare()
            .await
            .map_err(|e| anyhow!("while undeclaring the recorder's subscriber: {e}"))?;
        drop(queue);
        tokio::task::spawn_blocking(move || writer.join())
            .await
            .context("the recorder's writer thread")?
            .map_err(|_| anyhow!("the recorder's writer thread panicked"))?
    }
}

/// How to play a recording back.
#[derive(Clone, Debug)]
pub struct ReplayConfig {
    /// Only the topics this key expression includes are published.
    pub keys: String,
    /// 1 is the recorded pace; 2 twice as fast.
    pub speed: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            keys: "petrel/**".into(),
            speed: 1.0,
        }
    }
}

/// What a replay published.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplaySummary {
    pub published: BTreeMap<String, u64>,
    /// Messages of derived channels or outside `keys`.
    pub skipped: u64,
    /// The recorded span played (s of recording).
    pub span_s: f64,
    /// Stopped before the end.
    pub interrupted: bool,
}

/// One message to play: (log time, topic, payload).
pub type Played = (u64, String, Vec<u8>);

/// The bus messages of a recording that `keys` includes, in log-time order,
/// and how many were left out (derived channels, other keys).
pub fn read_bus_messages(file: &Path, keys: &str) -> Result<(Vec<Played>, u64)> {
    let filter =
        KeyExpr::try_from(keys.to_string()).map_err(|e| anyhow!("--keys `{keys}` is not a key expression: {e}"))?;
    let buf = std::fs::read(file).with_context(|| format!("cannot read the recording {}", file.display()))?;
    if !buf.starts_with(mcap::MAGIC) {
        bail!(
            "{} is not an MCAP file (it does not start with MCAP's magic bytes)",
            file.display()
        );
    }
    let mut out = Vec::new();
    let mut skipped = 0;
    let stream = mcap::MessageStream::new(&buf).with_context(|| format!("{} is not an MCAP file", file.display()))?;
    for m in stream {
        let m = m.with_context(|| format!("{} is damaged", file.display()))?;
        let topic = &m.channel.topic;
        let on_bus =
            !topic.starts_with(DERIVED_PREFIX) && KeyExpr::try_from(topic.as_str()).is_ok_and(|k| filter.includes(&k));
        if on_bus {
            out.push((m.log_time, topic.clone(), m.data.into_owned()));
        } else {
            skipped += 1;
        }
    }
    out.sort_by_key(|p| p.0);
    Ok((out, skipped))
}

/// Plays `file` onto the bus at its recorded pace (times `speed`), each
/// message on its topic as it was recorded; `progress(done, total)` after
/// each message.
pub async fn replay(
    session: &Session,
    file: &Path,
    config: &ReplayConfig,
    shutdown: Shutdown,
    mut progress: impl FnMut(u64, u64),
) -> Result<ReplaySummary> {
    if !(config.speed > 0.0 && config.speed.is_finite()) {
        bail!("the replay speed must be a positive number, got {}", config.speed);
    }
    let (messages, skipped) = read_bus_messages(file, &config.keys)?;
    let mut summary = ReplaySummary {
        skipped,
        ..Default::default()
    };
    let Some(first) = messages.first().map(|m| m.0) else {
        return Ok(summary);
    };
    let start = tokio::time::Instant::now();
    let total = messages.len() as u64;
    for (i, (log_ns, topic, data)) in messages.into_iter().enumerate() {
        let offset = Duration::from_secs_f64((log_ns - first) as f64 * 1e-9 / config.speed);
        tokio::select! {
            _ = tokio::time::sleep_until(start + offset) => {}
            _ = shutdown.wait() => {
                summary.interrupted = true;
                break;
            }
        }
        session
            .put(&topic, data)
            .await
            .map_err(|e| anyhow!("cannot publish on {topic}: {e}"))?;
        *summary.published.entry(topic).or_insert(0) += 1;
        summary.span_s = (log_ns - first) as f64 * 1e-9;
        progress(i as u64 + 1, total);
    }
    Ok(summary)
}
