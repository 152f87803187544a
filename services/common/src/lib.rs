//! `petrel-service`: what every service shares — the zenoh connection flags,
//! opening a session, the shutdown signal, the statistics every service
//! answers its status query with, its liveliness token, decoding a sample
//! with the malformed-message counter, and settings files.

pub mod faults;

use anyhow::{anyhow, bail, Context, Result};
use petrel_msgs::{pb, MessageError};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use zenoh::liveliness::LivelinessToken;
use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

/// Batches each data queue of a zenoh link holds (zenoh's largest; its
/// default is 2), allocated only when used.
pub const QUEUE_BATCHES: usize = 16;

/// The largest message a service can publish from a zenoh callback with
/// the one-thread layout: what the queue holds, less a batch's headers.
pub const LARGEST_QUEUED: usize = QUEUE_BATCHES * 65_000;

/// The zenoh session mode.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Peer,
    Client,
    Router,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// The connection flags every Petrel binary shares (zenoh's `CommonArgs`).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ZenohArgs {
    /// The zenoh session mode [default: peer, or what --config says].
    #[arg(short, long, value_enum)]
    pub mode: Option<Mode>,
    /// An endpoint to connect to, e.g. tcp/127.0.0.1:7447 or
    /// tls/router:7447 (repeatable; or comma-separated in $PETREL_CONNECT).
    #[arg(short = 'e', long, env = "PETREL_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// An endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; or
    /// comma-separated in $PETREL_LISTEN).
    #[arg(short = 'l', long, env = "PETREL_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// TLS with mutual authentication: the CA that signed every certificate
    /// of the deployment (zenoh's transport/link/tls/root_ca_certificate;
    /// `petrel-ctl certs` makes one). With --tls-cert and --tls-key.
    #[arg(long, env = "PETREL_TLS_CA", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// This session's certificate, its role's name as the common name.
    #[arg(long, env = "PETREL_TLS_CERT", requires = "tls_ca")]
    pub tls_cert: Option<PathBuf>,
    /// This session's private key.
    #[arg(long, env = "PETREL_TLS_KEY", requires = "tls_ca")]
    pub tls_key: Option<PathBuf>,
    /// A zenoh configuration file (JSON5); the flags above override it.
    #[arg(short = 'c', long)]
    pub config: Option<PathBuf>,
    /// Any zenoh setting as KEY:VALUE with VALUE in JSON5 (repeatable), e.g.
    /// --cfg 'transport/unicast/max_links:2'.
    #[arg(long = "cfg", value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
    /// Turn multicast scouting on (off by default: Docker networks carry no
    /// multicast, so services connect to explicit endpoints).
    #[arg(long)]
    pub multicast_scouting: bool,
}

impl ZenohArgs {
    /// A client of the router at `endpoint`.
    pub fn client_of(endpoint: &str) -> Self {
        ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec![endpoint.to_string()],
            ..ZenohArgs::default()
        }
    }

    /// The zenoh configuration these flags describe.
    pub fn to_config(&self) -> Result<Config> {
        let mut c = match &self.config {
            Some(p) => Config::from_file(p)
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("while reading the zenoh config {}", p.display()))?,
            None => Config::default(),
        };
        let mut set = |key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(anyhow::Error::from_boxed)
                .with_context(|| format!("while setting zenoh's {key} = {value}"))
        };
        if let Some(m) = self.mode {
            set("mode", format!("\"{}\"", m.name()))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", serde_json::to_string(&self.connect)?)?;
            // A lost router is tried again every 0.2 s at first, never
            // less often than every 0.5 s (zenoh's default: 1 s doubling
            // to 4 s, which left plans stopped up to 2 s after a router
            // that was down for 1 s came back).
            set(
                "connect/retry",
                "{period_init_ms: 200, period_max_ms: 500, period_increase_factor: 1.5}".into(),
            )?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", serde_json::to_string(&self.listen)?)?;
        }
        set("scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        // Room for a large message (a forecast of a hundred primitives is
        // 107 KB) in each data queue before the link's sender task has sent
        // any of it: zenoh's 2 batches of 64 KB made a third fragment wait
        // for that task, which cannot run while a subscriber's callback (the
        // tracker's) publishes from zenoh's own thread, or the in-process
        // router forwards on it (`petrel run`'s one-thread layout); after
        // its deadline the message was dropped, every time, with no error.
        for priority in ["data_high", "data", "data_low"] {
            set(
                &format!("transport/link/tx/queue/size/{priority}"),
                QUEUE_BATCHES.to_string(),
            )?;
        }
        if let (Some(ca), Some(cert), Some(key)) = (&self.tls_ca, &self.tls_cert, &self.tls_key) {
            let path = |p: &PathBuf| serde_json::to_string(&p.display().to_string());
            set("transport/link/tls/root_ca_certificate", path(ca)?)?;
            // The same identity whether this session listens or connects.
            set("transport/link/tls/listen_certificate", path(cert)?)?;
            set("transport/link/tls/listen_private_key", path(key)?)?;
            set("transport/link/tls/connect_certificate", path(cert)?)?;
            set("transport/link/tls/connect_private_key", path(key)?)?;
            set("transport/link/tls/enable_mtls", "true".into())?;
        }
        for kv in &self.cfg {
            let (k, v) = kv
                .split_once(':')
                .ok_or_else(|| anyhow!("--cfg `{kv}` is not KEY:VALUE"))?;
            set(k, v.to_string())?;
        }
        Ok(c)
    }
}

/// Opens a zenoh session with `args`.
pub async fn open(args: &ZenohArgs) -> Result<Session> {
    let config = args.to_config()?;
    zenoh::open(config)
        .await
        .map_err(anyhow::Error::from_boxed)
        .context("while opening the zenoh session")
}

/// Turns a zenoh error into an `anyhow` one with what was being done.
pub trait ZContext<T> {
    fn zctx(self, what: impl FnOnce() -> String) -> Result<T>;
}

impl<T> ZContext<T> for zenoh::Result<T> {
    fn zctx(self, what: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| anyhow::Error::from_boxed(e).context(format!("while {}", what())))
    }
}

/// The shutdown signal every service's `run` takes: cheap to clone, set once.
#[derive(Clone)]
pub struct Shutdown(watch::Receiver<bool>);

/// Sets the [`Shutdown`] it was made with.
#[derive(Clone)]
pub struct ShutdownTrigger(Arc<watch::Sender<bool>>);

impl ShutdownTrigger {
    pub fn trigger(&self) {
        self.0.send_replace(true);
    }
}

impl Shutdown {
    pub fn new() -> (ShutdownTrigger, Shutdown) {
        let (tx, rx) = watch::channel(false);
        (ShutdownTrigger(Arc::new(tx)), Shutdown(rx))
    }

    /// Set on Ctrl-C or SIGTERM (`docker stop`).
    pub fn on_signals() -> Shutdown {
        let (trigger, shutdown) = Shutdown::new();
        tokio::spawn(async move {
            wait_for_signal().await;
            tracing::info!("shutting down");
            trigger.trigger();
        });
        shutdown
    }

    pub fn is_set(&self) -> bool {
        *self.0.borrow()
    }

    /// Resolves once set.
    pub async fn wait(&self) {
        let mut rx = self.0.clone();
        let _ = rx.wait_for(|v| *v).await;
    }
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Logs to stderr, at `RUST_LOG` or info.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour only for a person at a terminal, not in files or docker logs.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

#[derive(Default)]
struct StatsInner {
    state: String,
    message: String,
    counters: BTreeMap<String, f64>,
}

/// A service's statistics and state, shared by its tasks; its status query
/// answers with them.
#[derive(Clone, Default)]
pub struct Stats(Arc<Mutex<StatsInner>>);

impl Stats {
    fn lock(&self) -> std::sync::MutexGuard<'_, StatsInner> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn add(&self, key: &str, v: f64) {
        *self.lock().counters.entry(key.to_string()).or_default() += v;
    }

    pub fn set(&self, key: &str, v: f64) {
        self.lock().counters.insert(key.to_string(), v);
    }

    pub fn get(&self, key: &str) -> f64 {
        self.lock().counters.get(key).copied().unwrap_or(0.0)
    }

    /// Every counter, by name.
    pub fn counters(&self) -> BTreeMap<String, f64> {
        self.lock().counters.clone()
    }

    pub fn set_state(&self, state: &str, message: impl Into<String>) {
        let mut s = self.lock();
        s.state = state.to_string();
        s.message = message.into();
    }

    pub fn state(&self) -> String {
        self.lock().state.clone()
    }

    /// The status message of `service`.
    pub fn status(&self, drone: &str, service: &str) -> pb::Status {
        let s = self.lock();
        pb::Status {
            header: Some(petrel_msgs::header(drone, 0, 0.0)),
            service: service.to_string(),
            state: s.state.clone(),
            stats: s.counters.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            message: s.message.clone(),
        }
    }
}

/// Decodes and validates a sample; a message that fails either is logged and
/// counted (`malformed`, and `malformed:<what>`), never fatal.
pub fn accept<M, T>(
    sample: &Sample,
    stats: &Stats,
    what: &str,
    validate: impl FnOnce(M) -> Result<T, MessageError>,
) -> Option<T>
where
    M: prost::Message + Default,
{
    accept_bytes(
        sample.key_expr().as_str(),
        &sample.payload().to_bytes(),
        stats,
        what,
        validate,
    )
}

/// What one query got back first.
#[derive(Debug)]
pub enum Answer {
    /// A reply's payload.
    Replied(Vec<u8>),
    /// An error reply: the queryable's reason.
    Refused(String),
    /// No reply within the wait (no queryable matched, or it was lost).
    Nothing,
}

/// Asks `key` once (with `payload`) and waits up to `wait` for the first
/// reply: the operator's commands (`petrel-ctl`) and the simulator's goal.
pub async fn ask_once(session: &Session, key: &str, payload: Option<Vec<u8>>, wait: Duration) -> Result<Answer> {
    let mut get = session.get(key).timeout(wait);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get.await.zctx(|| format!("querying {key}"))?;
    Ok(
        match tokio::time::timeout(wait + Duration::from_millis(500), replies.recv_async()).await {
            Ok(Ok(r)) => match r.result() {
                Ok(s) => Answer::Replied(s.payload().to_bytes().into_owned()),
                Err(e) => Answer::Refused(String::from_utf8_lossy(&e.payload().to_bytes()).to_string()),
            },
            _ => Answer::Nothing,
        },
    )
}

/// [`accept`] on a payload's bytes (the services' logic is tested this way,
/// with no network).
pub fn accept_bytes<M, T>(
    key: &str,
    bytes: &[u8],
    stats: &Stats,
    what: &str,
    validate: impl FnOnce(M) -> Result<T, MessageError>,
) -> Option<T>
where
    M: prost::Message + Default,
{
    if faults::drops(key) {
        stats.add("fault_dropped", 1.0);
        return None;
    }
    match petrel_msgs::decode::<M>(bytes).and_then(validate) {
        Ok(v) => Some(v),
        Err(e) => {
            tracing::warn!(key, "refused a {what} message: {:#}", anyhow::Error::from(e));
            stats.add("malformed", 1.0);
            stats.add(&format!("malformed:{what}"), 1.0);
            None
        }
    }
}

/// A service's presence on the bus: its liveliness token
/// (`petrel/alive/<service>/<id>`) and its status queryable. Dropping it
/// undeclares both.
pub struct Presence {
    _token: LivelinessToken,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Presence {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Announces `service`/`id` and answers status queries on `status_key`.
pub async fn announce(
    session: &Session,
    service: &str,
    id: &str,
    drone: &str,
    status_key: String,
    stats: Stats,
) -> Result<Presence> {
    let queryable = session
        .declare_queryable(status_key.clone())
        .await
        .zctx(|| format!("declaring the status queryable {status_key}"))?;
    let (drone, service_name) = (drone.to_string(), service.to_string());
    let task = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let bytes = petrel_msgs::encode(&stats.status(&drone, &service_name));
            // Reply on our own key: replies on the query's (wildcard) key
            // would be consolidated into one.
            if let Err(e) = query.reply(status_key.clone(), bytes).await {
                tracing::warn!("could not answer a status query: {e}");
            }
        }
    });
    let key = petrel_msgs::keys::alive(service, id);
    let token = session
        .liveliness()
        .declare_token(key.clone())
        .await
        .zctx(|| format!("declaring the liveliness token {key}"))?;
    Ok(Presence { _token: token, task })
}

/// Publishes a message on `key` (logging, not failing, when it cannot).
pub async fn put(session: &Session, key: &str, m: &impl prost::Message) {
    if let Err(e) = session.put(key, petrel_msgs::encode(m)).await {
        tracing::warn!("could not publish on {key}: {e}");
    }
}

/// [`put`] without awaiting, for a subscriber's callback (zenoh's own
/// thread, where a service answers a message without a hop through the
/// async runtime).
pub fn put_now(session: &Session, key: &str, m: &impl prost::Message) {
    let bytes = petrel_msgs::encode(m);
    if bytes.len() > LARGEST_QUEUED {
        // zenoh drops it (congestion control) without an error when its
        // link's sender cannot run meanwhile: say so, as it may be lost.
        tracing::warn!(
            "{} bytes on {key}, more than the {LARGEST_QUEUED} a link's queue holds: it may be dropped",
            bytes.len()
        );
    }
    if let Err(e) = session.put(key, bytes).wait() {
        tracing::warn!("could not publish on {key}: {e}");
    }
}

/// `m` locked; a holder that panicked leaves the value usable (a service's
/// state between messages, each handled whole).
pub fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Reads a TOML settings file into `T`, or `T::default()` without one.
pub fn load_settings<T: serde::de::DeserializeOwned + Default>(path: Option<&std::path::Path>) -> Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("while reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("while parsing {}", path.display()))
}

/// The flags saying which drone and mission a service serves.
#[derive(clap::Args, Clone, Debug)]
pub struct MissionArgs {
    /// The drone id (one key chunk).
    #[arg(long, default_value = "d1")]
    pub drone: String,
    /// A scenario file (TOML) giving the mission's dimension, control period,
    /// vehicle and workspace.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// The mission's dimension (2 or 3) when no scenario is given.
    #[arg(long)]
    pub dim: Option<usize>,
}

impl MissionArgs {
    pub fn check_drone(&self) -> Result<()> {
        if !petrel_msgs::keys::valid_drone_id(&self.drone) {
            anyhow::bail!(
                "drone id `{}` is not one key chunk (no '/', '*', '$', '?', '#')",
                self.drone
            );
        }
        Ok(())
    }

    pub fn scenario(&self) -> Result<Option<petrel_core::scenario::Scenario>> {
        self.scenario
            .as_ref()
            .map(|p| petrel_core::scenario::Scenario::load(p).map_err(anyhow::Error::from))
            .transpose()
    }

    /// The dimension from the scenario or `--dim`.
    pub fn dim(&self) -> Result<usize> {
        match (self.scenario()?, self.dim) {
            (Some(s), _) => Ok(s.dim),
            (None, Some(d @ (2 | 3))) => Ok(d),
            (None, Some(d)) => anyhow::bail!("--dim must be 2 or 3, got {d}"),
            (None, None) => anyhow::bail!("give --scenario FILE or --dim 2|3"),
        }
    }
}

/// Runs a service's future on a multi-thread runtime (zenoh needs one) until
/// it ends or Ctrl-C/SIGTERM, then closes the session.
pub fn serve<F, Fut>(zenoh: &ZenohArgs, f: F) -> Result<()>
where
    F: FnOnce(Session, Shutdown) -> Fut,
    Fut: std::future::Future<Output = Result<()>>,
{
    init_tracing();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    rt.block_on(async {
        let session = open(zenoh).await?;
        let shutdown = Shutdown::on_signals();
        let result = f(session.clone(), shutdown).await;
        if let Err(e) = session.close().await {
            tracing::warn!("closing the session: {e}");
        }
        result
    })
}

/// The services alive on the bus: `(service, id)` of every liveliness token.
pub async fn alive(session: &Session, timeout: Duration) -> Result<BTreeSet<(String, String)>> {
    let replies = session
        .liveliness()
        .get("petrel/alive/**")
        .timeout(timeout)
        .await
        .zctx(|| "querying the liveliness tokens".into())?;
    let mut out = BTreeSet::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            if let Some(service_id) = petrel_msgs::keys::parse_alive(s.key_expr().as_str()) {
                out.insert(service_id);
            }
        }
    }
    Ok(out)
}

/// Waits until every service of `names` has a liveliness token: a name is
/// `service` (any of its ids) or `service/id` (that one).
pub async fn wait_for_services(
    session: &Session,
    names: &[String],
    timeout: Duration,
    shutdown: &Shutdown,
) -> Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        let live = alive(session, Duration::from_secs(1)).await?;
        let missing: Vec<&String> = names
            .iter()
            .filter(|n| {
                !live
                    .iter()
                    .any(|(s, id)| s == *n || n.split_once('/') == Some((s.as_str(), id.as_str())))
            })
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        if Instant::now() > deadline || shutdown.is_set() {
            bail!(
                "services not alive after {:.0} s: {}",
                timeout.as_secs_f64(),
                missing.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
            );
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Three finite numbers `a,b,c` (a flag's value, e.g. a NED position).
pub fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("`{x}`: {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [a, b, c] if v.iter().all(|x| x.is_finite()) => Ok([a, b, c]),
        _ => Err(format!("expected three finite numbers a,b,c, got `{s}`")),
    }
}
